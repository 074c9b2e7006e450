"""pipeline.compare: curves at common J_e, normalised RMSE, steady-state errors."""
import math

import numpy as np
import pytest

from pipeline.compare import compare_test, curve_on_grid, je_grid, monotone_axis, nrmse, steady_errors, steady_values
from pipeline.errors import UserError


def _table(Je, **cols):
    return {"J_e": np.asarray(Je, float), **{k: np.asarray(v, float) for k, v in cols.items()}}


def test_interpolation_at_common_Je_on_differently_sampled_tables():
    # the same curve J_s = 1e5 (1 - exp(-J_e/0.05)) sampled at two different sets of J_e
    def f(x):
        return 1e5 * (1 - np.exp(-x / 0.05))

    fine = np.linspace(0, 1, 4001)
    coarse = np.sort(np.random.default_rng(1).uniform(0, 1, 800))
    coarse[0], coarse[-1] = 0.0, 1.0
    a, b = _table(fine, J_s=f(fine)), _table(coarse, J_s=f(coarse))
    assert nrmse(a, b, "J_s") < 1e-3  # only interpolation error remains
    grid = je_grid(0.0, 1.0, 50)
    assert np.allclose(curve_on_grid(a, "J_s", grid), f(grid), rtol=1e-4, atol=1.0)


def test_nrmse_is_rms_difference_over_the_dem_range():
    Je = np.linspace(0, 1, 1001)
    dem = _table(Je, e=0.727 - 0.03 * Je)  # range 0.03
    model = _table(Je, e=0.727 - 0.03 * Je + 0.003)  # constant offset 0.003 = 10% of the range
    assert nrmse(model, dem, "e") == pytest.approx(0.1, rel=1e-9)
    # a window is scaled by the range of the whole DEM curve, not of the window
    assert nrmse(model, dem, "e", lo=0.9, hi=1.0) == pytest.approx(0.1, rel=1e-9)


def test_model_that_stops_early_gives_nan_not_a_flattering_number():
    Je = np.linspace(0, 1, 101)
    dem = _table(Je, J_s=Je)
    model = _table(Je[:50], J_s=Je[:50])
    assert np.isnan(nrmse(model, dem, "J_s"))
    assert nrmse(model, dem, "J_s", hi=0.4) == pytest.approx(0.0, abs=1e-12)
    # ... but two runs that both stop "at J_e = 1", a few 1e-9 apart, compare over the whole span
    short = _table(Je * (1 - 2e-9), J_s=Je)
    assert nrmse(short, dem, "J_s") == pytest.approx(0.0, abs=1e-6)


def test_rest_phase_axis_is_monotone_and_keeps_the_settled_row():
    # cooling: J_e creeps, dips by noise, then stays constant at rest while J_s settles
    Je = np.array([0.0, 0.1, 0.2, 0.19, 0.3, 0.3, 0.3])
    Js = np.array([0.0, 1.0, 2.0, 2.0, 3.0, 2.5, 2.2])
    x, rows = monotone_axis(_table(Je, J_s=Js))
    assert np.all(np.diff(x) > 0)
    assert rows[-1] == 6  # the last (settled) row of the constant-J_e run
    assert curve_on_grid(_table(Je, J_s=Js), "J_s", [0.3])[0] == 2.2


def test_steady_errors_relative_for_stress_absolute_for_void_ratio():
    Je = np.linspace(0, 1, 1001)
    dem = _table(Je, J_s=np.full_like(Je, 50e3), e=np.full_like(Je, 0.69), T=np.full_like(Je, 1e-4))
    model = _table(Je, J_s=np.full_like(Je, 55e3), e=np.full_like(Je, 0.70), T=np.full_like(Je, 2e-4))
    err = steady_errors(model, dem)
    assert err == pytest.approx({"J_s_rel": 0.1, "e_abs": 0.01, "T_rel": 1.0})
    # the steady value is the mean of the last 10% of the J_e span, not the last row
    dem["J_s"][-1] = 1e9
    assert steady_values(dem)["J_s"] == pytest.approx((50e3 * 100 + 1e9) / 101)


def test_compare_test_lists_every_curve_and_a_flat_dem_curve_is_an_error():
    Je = np.linspace(0, 1, 101)
    dem = _table(Je, J_s=Je, e=1 - Je, chi_xx=0.5 + Je, T=Je)
    out = compare_test(dem, dem)
    assert set(out) == {"nrmse_J_s", "nrmse_e", "nrmse_chi_xx", "J_s_rel", "e_abs", "T_rel"}
    assert out["nrmse_e"] == 0.0
    dem["e"] = np.full_like(Je, 0.7)
    with pytest.raises(UserError, match="constant"):
        nrmse(dem, dem, "e")


def test_grid_resolves_the_start_and_rejects_bad_windows():
    g = je_grid(0.0, 1.0, 40)
    assert g[0] == 0.0 and g[-1] == 1.0 and np.all(np.diff(g) > 0)
    assert (g < 0.01).sum() >= 6  # the steep start of J_s-J_e is sampled
    with pytest.raises(UserError):
        je_grid(0.5, 0.1, 40)


def test_nrmse_of_a_dem_table_that_stops_one_output_row_past_the_end():
    """The DEM stops at its first output row at or past Je_end (H_0-10_1: 1.00056 for 1); a model
    run ending at 1 exactly is compared over [0, 1], not declared short of the window (NaN)."""
    from pipeline.compare import nrmse
    J = np.linspace(0.0, 1.00056, 1001)
    dem = {"J_e": J, "J_s": 1e4 * np.tanh(J / 0.05)}
    Jm = np.linspace(0.0, 1.0, 400)
    model = {"J_e": Jm, "J_s": 1.02e4 * np.tanh(Jm / 0.05)}
    v = nrmse(model, dem, "J_s")
    g = je_grid(0.0, 1.0, 200)  # the window ends where the model does
    expected = np.sqrt(np.mean((200.0 * np.tanh(g / 0.05)) ** 2)) / np.ptp(dem["J_s"])
    assert np.isfinite(v) and v == pytest.approx(expected, rel=1e-3)


def test_a_dem_test_that_went_on_past_je_end_is_compared_over_the_test_as_defined():
    """H_0-10_1 has Je_max: its DEM table goes on past Je_end = 1 until steady (to 1.144 on
    FrictViscoMat), the model run ends at Je_end. The report's and the calibration's fit are over
    [0, Je_end], finite; over the DEM's whole span the model is short and the nRMSE is NaN."""
    from figures.metrics import test_metrics
    from pipeline.campaign import load_campaign
    test = load_campaign().test("H_0-10_1")
    J = np.linspace(0.0, 1.144, 1145)
    dem = {"t": J / 10.0, "J_e": J, "J_s": 1e4 * np.tanh(J / 0.05), "e": 0.70 - 0.01 * np.tanh(J / 0.2),
           "chi_xx": 0.6 + 0.05 * np.tanh(J / 0.1), "T": np.full(J.size, 1e-4), "E_el": np.full(J.size, 5.0),
           "E_kf": np.full(J.size, 1.0)}
    Jm = np.linspace(0.0, test.Je_end, 400)
    model = {"t": Jm / 10.0, "J_e": Jm, "J_s": 1.02e4 * np.tanh(Jm / 0.05), "e": 0.70 - 0.011 * np.tanh(Jm / 0.2),
             "chi_xx": 0.6 + 0.05 * np.tanh(Jm / 0.1), "T": np.full(Jm.size, 1e-4),
             "E_el": np.full(Jm.size, 5.0), "E_kf": np.full(Jm.size, 1.0)}
    assert math.isnan(nrmse(model, dem, "J_s"))
    m = test_metrics(test, dem, model)
    for c in ("J_s", "e"):
        assert m.nrmse[c] == pytest.approx(nrmse(model, dem, c, hi=test.Je_end), rel=1e-12) and m.nrmse[c] > 0
