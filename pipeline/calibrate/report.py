"""The calibration report (Markdown): provenance, the critical void ratios, every stage, the
joint refinement, the calibrated set beside Table 3, identifiability, fit and campaign check."""
from __future__ import annotations

import dataclasses
import math

from constitutive import critical_state
from constitutive.params import Collisional, QuasiStatic
from pipeline.calibrate.check import DEM_START
from pipeline.calibrate.fit import REOPT
from pipeline.calibrate.run import Result
from pipeline.calibrate.spec import QS_NAMES
from pipeline.compare import CURVES
from pipeline.critical_state_dem import I_QS, I_SPAN


def _g(v: float) -> str:
    return "-" if math.isnan(v) else "inf" if not math.isfinite(v) else f"{v:.4g}"


def _pct(v: float) -> str:
    return "inf" if not math.isfinite(v) else (f"{100 * v:.3g}%" if v < 10 else ">1000%")


def _joint_verdict(result: Result) -> str:
    """Why the joint refinement was kept or not (the report's title of its section)."""
    if result.joint_kept:
        return "kept"
    if result.joint.rmse >= result.joint.rmse_start:
        return "not kept: it did not lower the joint RMSE"
    failed = [n for n, (err, _) in (result.joint_checks or {}).items() if err]
    return f"not kept: it lowered the joint RMSE, but the refined set fails on {', '.join(failed)}"


def _check_table(checks: dict, cpu_limit: float, failed_note: str) -> list[str]:
    failed = [n for n, (err, _) in checks.items() if err]
    return [f"Each test of the campaign run as `phasebench model run` does (and from the DEM specimens' initial "
            f"void ratio, as the figures do: rows marked{DEM_START}), at most {cpu_limit:g} s of CPU time each: "
            + (f"**{len(failed)} of {len(checks)} fail{failed_note}.**" if failed else f"all {len(checks)} run."),
            "", "| test | result | wall [s] |", "|---|---|---|"] + \
        [f"| {n} | {err or 'ok'} | {wall:.1f} |" for n, (err, wall) in checks.items()]


def _critical_section(crit, a: float) -> list[str]:
    """The critical-state inputs (critical.CriticalInputs) and the points they come from."""
    L = [f"At critical state Psi = 0 (Eqs. 22, 34): e_c = e + 2 I1/(3 a E_p), a = 0.75 mu_p + 1.23 = {a:.4g} "
         "(Eq. 23). Steady e, I1, eta and I: the post-processing's steady point (pipeline.postprocess.detect_steady: "
         "means over the last J_e window, steady if trend and scatter are within its tolerances). "
         "The DEM gives only the total I1, not its quasi-static part: "
         "the pressure term is below 1e-4 at 150 kPa, so this choice moves e_c by less than 1e-4.", ""]
    if crit.source == "steady":
        L += [f"Source \"steady\" (Section 4; pipeline/critical_state_dem.py): the drained tests of [critical] tests "
              f"that are steady in J_s and e by the criterion (a critical state is the limit for T -> 0, Section 3.2: "
              f"T's own trend is not part of it) at I <= {I_QS:g}; e_cc and M_cs(0) at alpha 0, e_ce at 60 deg, each "
              "the intercept at I = 0 of a straight line through the points in I (points within a factor "
              f"{I_SPAN:g} in I: their mean); gamma from M_cs(0) by inverting Eq. 36. "
              f"**M_cs(0) = {crit.M_cs0:.4f}, gamma = {crit.gamma:.4f}** "
              f"(Table 3: gamma {QuasiStatic().gamma:g}, M_cs(0) {critical_state.M_cs(0.0, QuasiStatic().gamma):.4f}); "
              "gamma is fixed, no stage fits it.", ""]
    else:
        L += ["Source \"ends\": e_cc and e_ce from the last window of the compression and extension tests, steady "
              "or not; gamma is fitted by a stage.", ""]
    L += [f"e_cc = {crit.e_cc:.4f} (ERRATA estimate {Collisional().e_cc:g}), "
          f"e_ce = {crit.e_ce:.4f} (ERRATA estimate {Collisional().e_ce:g}).", "",
          "| test | alpha [deg] | steady by the criterion | I | e | I1 [kPa] | eta | e_c | used |",
          "|---|---|---|---|---|---|---|---|---|"]
    L += [f"| {r.test} | {r.lode_deg:g} | {'yes' if r.steady else 'NO (end window)'} | {_g(r.I)} | {r.e:.4f} "
          f"| {r.I1 / 1e3:.1f} | {_g(r.eta)} | {r.e_c:.4f} | {'yes' if r.used else 'no'} |"
          for r in crit.points.itertuples()]
    return L


def report(result: Result, header: dict) -> str:
    """The calibration report (Markdown): provenance, e_c derivation, every stage, the joint
    refinement, the calibrated set beside Table 3, identifiability and the fit per curve."""
    spec, ref, table3 = result.spec, result.reference, dataclasses.asdict(QuasiStatic())
    L = [f"# Calibration on the DEM: {header['title']}", "",
         f"Produced by `{header['command']}` (pipeline/calibrate/, Section 4 of the paper), code version "
         f"{header['code_version']}, {header['created_utc']} on {header['host']}; spec {header['spec']}. "
         f"Wall time {result.seconds:.0f} s on {result.jobs} process(es), {result.runs} model runs "
         f"(driver step factor refine = {spec.refine:g} in the stages, {header['final_refine']} in the fit report), "
         f"{spec.n_points} J_e points per curve.", "",
         f"Reference data: {ref.source}", ""]
    L += [f"- {t}: {v}" for t, v in ref.version.items()]
    L += ["", "Initial state: every model run starts at its reference test's first-row void ratio "
          "(campaign.started_at), not at the campaign's e0 (the paper's value, which our DEM specimens miss): "
          + ", ".join(f"{t} e0 = {e:.4f} (campaign {result.campaign_e0[t]:g})" for t, e in ref.e0.items()) + "."]
    m = result.params.micro
    col = result.params.collisional
    a = critical_state.a(m.mu_p)
    L += ["", "## Fixed inputs", "",
          f"Table 1 (campaign.toml [micro], the DEM's particles): rho_p = {m.rho_p:g} kg/m^3, d = {m.d:g} m, "
          f"E_p = {m.E_p / 1e6:g} MPa, mu_p = {m.mu_p:g}, eps_n = {m.eps_n:g}; e_m = {col.e_m:g} (ERRATA A3), "
          f"e_rcp = {col.e_rcp:g}, e_f = {col.e_f:g} (Appendix B).", "",
          "## Critical state from the DEM steady states", ""] + _critical_section(result.critical, a)
    L += ["", "## Stages", "",
          "Each stage: scipy.optimize.least_squares (trf, bounded), variables scaled by their start values, "
          "forward-difference Jacobian (step "
          f"{spec.diff_step:g} relative) with its columns run in parallel. Residuals: model minus DEM at common "
          "J_e, each curve divided by its DEM range and by sqrt(points); RMSE = root of the mean over the "
          "stage's curves of NRMSE^2. Standard error: (J^T J)^-1 scaled by the residual variance (it ignores "
          "the correlation of the residuals along a curve, so read it as a lower bound). Profile rise: the "
          f"parameter moved by {_pct(spec.identify_tol)} of its value, the others re-optimised (linearised, "
          f"within their bounds and +-{_pct(REOPT)}), the root of the rise of the sum of squared NRMSEs; below "
          f"{spec.profile_rmse:g} the profile is flat and the parameter is called unidentifiable.", ""]
    for k, st in enumerate(result.stages + ((result.joint,) if result.joint else ()), 1):
        title = st.name if st is not result.joint else f"{st.name} ({_joint_verdict(result)})"
        L += [f"### {k}. {title}", "", st.note + ".", "", "Curves: " + "; ".join(st.curves) + ".", "",
              f"| parameter | start | bounds | fitted | std. error | profile rise at +-{_pct(spec.identify_tol)} "
              "| identifiable |", "|---|---|---|---|---|---|---|"]
        for n, x0, lo, hi, x, s, w, ok in zip(st.names, st.start, st.lower, st.upper, st.x, st.sigma, st.rise,
                                              st.identifiable):
            L.append(f"| {n} | {_g(x0)} | [{_g(lo)}, {_g(hi)}] | {_g(x)} | {_g(s)} ({_pct(s / abs(x))}) | {w:.4f} "
                     f"| {'yes' if ok else 'no'} |")
        L += ["", f"RMSE {st.rmse_start:.4f} at the start, {st.rmse:.4f} at the end; per curve "
              + ", ".join(f"{c}: {v:.4f}" for c, v in zip(st.curves, st.curve_nrmse))
              + f". {st.runs} model runs ({st.failures} failed), {st.nfev} evaluations, {st.njev} Jacobians, "
              f"{st.seconds:.0f} s; optimizer: {st.message}", ""]
        if st is result.joint and result.joint_checks is not None and not result.joint_kept:
            L += ["The refined set on every campaign test:", ""] + \
                _check_table(result.joint_checks, spec.run_cpu_limit, "; the staged set is kept") + [""]
    ident = result.identifiability()
    cal = dataclasses.asdict(result.params.quasi_static)
    L += ["## The calibrated set beside Table 3", "",
          "Joint refinement " + ("not run." if result.joint is None else
                                 ("kept: the values below are the refined ones." if result.joint_kept else
                                  f"{_joint_verdict(result)}: the values below are the staged ones.")), "",
          "| parameter | calibrated | Table 3 | calibrated / Table 3 | rel. std. error "
          f"| profile rise at +-{_pct(spec.identify_tol)} | identifiable |", "|---|---|---|---|---|---|---|"]
    fixed = spec.critical.fixed
    for n in QS_NAMES:
        ok, w, s = ident.get(n, (False, 0.0, math.inf))
        L.append(f"| {n} | {_g(cal[n])} | {_g(table3[n])} | {cal[n] / table3[n]:.3f} | "
                 + ("set by the critical states (not fitted) | - | - |" if n in fixed else
                    f"{_pct(s)} | {w:.4f} | {'yes' if ok else 'no'} |"))
    flat = [n for n in QS_NAMES if n not in fixed and not ident.get(n, (False,))[0]]
    L += ["", "## Parameters the data do not identify", ""]
    if flat:
        L += [f"- {n}: flat profile: moved by {_pct(spec.identify_tol)}, the others re-optimised, the fit "
              f"worsens by {ident[n][1]:.4f} < {spec.profile_rmse:g} (NRMSE in quadrature)" if n in ident else
              f"- {n}: fitted in no stage" for n in flat]
    else:
        L.append(f"None: moving any parameter by {_pct(spec.identify_tol)} worsens the fit by at least "
                 f"{spec.profile_rmse:g}.")
    L += ["", f"## Fit quality (whole tests, driver step factor {header['final_refine']})", "",
          "Normalised RMSE (pipeline.compare.nrmse: RMS difference at common J_e over the DEM curve's range).", "",
          "| test | " + " | ".join(f"{c}-J_e" for c in CURVES) + " |", "|---|" + "---|" * len(CURVES)]
    for t in spec.calibration_tests:
        L.append(f"| {t} | " + " | ".join(f"{result.fit[(t, c)]:.4f}" for c in CURVES) + " |")
    if result.checks is not None:
        L += ["", "## The calibrated set on every campaign test", ""] + \
            _check_table(result.checks, spec.run_cpu_limit, "; the parameters are not written")
    return "\n".join(L) + "\n"
