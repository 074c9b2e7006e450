"""Model parameters: Table 1 (micro inputs), Table 2 (collisional), Table 3 (quasi-static).

Frozen dataclasses in SI units, validated on construction; TOML in and out. A parameter file
must give every key of the tables it contains; unknown keys are errors (no silent defaults).
The dataclass defaults are the paper's values (ERRATA A1-A3 where the table lost them).
"""
from __future__ import annotations

import dataclasses
import math
import os
import tempfile
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

import tomli_w


class ParamsError(ValueError):
    """A parameter is unknown, missing or out of its allowed range."""


def _check(name: str, value: float, lo: float, hi: float, *, lo_open=False, hi_open=False) -> None:
    """Raise ParamsError unless lo <(=) value <(=) hi."""
    ok_lo = value > lo if lo_open else value >= lo
    ok_hi = value < hi if hi_open else value <= hi
    if not (isinstance(value, (int, float)) and math.isfinite(value) and ok_lo and ok_hi):
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        raise ParamsError(f"{name} = {value!r} is out of range {left}{lo}, {hi}{right}")


@dataclass(frozen=True)
class Micro:
    """Table 1: particle properties (inputs, never fitted).

    rho_p [kg/m^3] density, d [m] diameter, E_p [Pa] Young modulus, mu_p [-] interparticle
    friction, eps_n [-] normal restitution coefficient.
    """

    rho_p: float = 2600.0
    d: float = 1.0e-3
    E_p: float = 750.0e6
    mu_p: float = 0.35
    eps_n: float = 0.9

    def __post_init__(self):
        _check("micro.rho_p", self.rho_p, 0.0, 1e5, lo_open=True)
        _check("micro.d", self.d, 0.0, 1.0, lo_open=True)
        _check("micro.E_p", self.E_p, 0.0, 1e13, lo_open=True)
        _check("micro.mu_p", self.mu_p, 0.0, 2.0)
        _check("micro.eps_n", self.eps_n, 0.0, 1.0, lo_open=True, hi_open=True)


@dataclass(frozen=True)
class Collisional:
    """Table 2: void ratios of the collisional part [-].

    e_cc, e_ce: jamming (critical) void ratios in compression and extension (ERRATA A1, A2);
    e_m: void ratio where g0 joins the dilute form (ERRATA A3); e_rcp: random close packing;
    e_f: freezing point of the correlated motion (Appendix B).
    """

    e_cc: float = 0.69  # ERRATA A1
    e_ce: float = 0.705  # ERRATA A2
    e_m: float = 1.5  # ERRATA A3
    e_rcp: float = 0.57
    e_f: float = 1.04

    def __post_init__(self):
        _check("collisional.e_rcp", self.e_rcp, 0.0, 5.0, lo_open=True)
        for name in ("e_cc", "e_ce"):
            _check(f"collisional.{name}", getattr(self, name), self.e_rcp, self.e_m, lo_open=True, hi_open=True)
        _check("collisional.e_m", self.e_m, max(self.e_cc, self.e_ce), 10.0, lo_open=True)
        _check("collisional.e_f", self.e_f, self.e_rcp, 10.0, lo_open=True)


@dataclass(frozen=True)
class QuasiStatic:
    """Table 3: the 13 quasi-static parameters.

    E [Pa], nu [-]: linear isotropic elasticity (3.2.1); beta, gamma: yield function (Eq. 15);
    delta_1, delta_2: flow rule (Eq. 21); theta_cc, theta_ce, theta_psi, c_pc, c_ppsi:
    kinematic hardening (Eqs. 26-30; theta_ec = theta_ce, c_pt = c_pp = c_ppsi, ERRATA B12);
    B_p, xi_psi: isotropic hardening (Eqs. 31-32).
    """

    E: float = 500.0e6
    nu: float = 0.3
    beta: float = 0.5
    gamma: float = 3.185
    delta_1: float = 4.7
    delta_2: float = 0.8
    theta_cc: float = 0.145
    theta_ce: float = 0.129
    theta_psi: float = 0.5
    c_pc: float = 35.0
    c_ppsi: float = 640.0
    B_p: float = 0.001
    xi_psi: float = 3.4

    def __post_init__(self):
        _check("quasi_static.E", self.E, 0.0, 1e12, lo_open=True)
        _check("quasi_static.nu", self.nu, -1.0, 0.5, lo_open=True, hi_open=True)
        _check("quasi_static.beta", self.beta, 0.0, 100.0, lo_open=True)
        # Eq. 36 needs gamma > 3 (sqrt((gamma-1)/(gamma-3))); Matsuoka-Nakai: I1 I2/I3 = 3 gamma > 9.
        _check("quasi_static.gamma", self.gamma, 3.0, 100.0, lo_open=True)
        _check("quasi_static.delta_1", self.delta_1, -1e3, 1e3)
        _check("quasi_static.delta_2", self.delta_2, -1e3, 1e3)
        for name in ("theta_cc", "theta_ce"):
            _check(f"quasi_static.{name}", getattr(self, name), 0.0, math.pi / 2, hi_open=True)
        _check("quasi_static.theta_psi", self.theta_psi, -1e3, 1e3)
        _check("quasi_static.c_pc", self.c_pc, 0.0, 1e6)
        _check("quasi_static.c_ppsi", self.c_ppsi, -1e6, 1e6)
        _check("quasi_static.B_p", self.B_p, 0.0, 1.0, lo_open=True)
        _check("quasi_static.xi_psi", self.xi_psi, -1e3, 1e3)


@dataclass(frozen=True)
class Params:
    """All model parameters: micro (Table 1), collisional (Table 2), quasi_static (Table 3)."""

    micro: Micro = Micro()
    collisional: Collisional = Collisional()
    quasi_static: QuasiStatic = QuasiStatic()


_SECTIONS = {"micro": Micro, "collisional": Collisional, "quasi_static": QuasiStatic}


def section_from_dict(cls, table: dict, where: str):
    """Build dataclass `cls` from a TOML table, every field required, unknown keys rejected."""
    names = [f.name for f in fields(cls)]
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise ParamsError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(names)}")
    missing = [n for n in names if n not in table]
    if missing:
        raise ParamsError(f"{where}: missing key(s) {', '.join(missing)}")
    values = {}
    for n in names:
        v = table[n]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ParamsError(f"{where}: {n} must be a number, got {v!r}")
        values[n] = float(v)
    try:
        return cls(**values)
    except ParamsError as exc:
        raise ParamsError(f"{where}: {exc}") from None


def params_from_dict(data: dict, where: str = "parameters") -> Params:
    """Params from a dict with the tables [micro], [collisional], [quasi_static] (all required)."""
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ParamsError(f"{where}: unknown table(s) {', '.join(unknown)}; allowed: {', '.join(_SECTIONS)}")
    missing = [s for s in _SECTIONS if s not in data]
    if missing:
        raise ParamsError(f"{where}: missing table(s) {', '.join(missing)}")
    return Params(**{s: section_from_dict(cls, data[s], f"{where} [{s}]") for s, cls in _SECTIONS.items()})


def params_to_dict(params: Params) -> dict:
    """The TOML-ready dict of `params` (inverse of params_from_dict)."""
    return {s: dataclasses.asdict(getattr(params, s)) for s in _SECTIONS}


def read_toml(path: str | os.PathLike, what: str, error: type[Exception] = ParamsError) -> dict:
    """The TOML file at `path` as a dict; error(one line naming the file and `what` it should
    be, e.g. "parameter file") if it is missing or unreadable. The project's one TOML reader."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise error(f"{path}: cannot read {what}: {exc}") from None


def load_params(path: str | os.PathLike) -> Params:
    """Read a complete parameter file (TOML); ParamsError names the file and the key."""
    return params_from_dict(read_toml(path, "parameter file"), where=str(path))


def atomic_output(path: str | os.PathLike, write) -> None:
    """Call write(binary file object) on a temporary file in `path`'s folder, then rename it
    to `path`: a reader never sees half a file, an error leaves none. The file gets the usual
    permissions (0666 less the umask), not mkstemp's 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def atomic_write(path: str | os.PathLike, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically (`atomic_output`)."""
    atomic_output(path, lambda fh: fh.write(text.encode()))


def save_params(params: Params, path: str | os.PathLike, header: str = "") -> None:
    """Write `params` as TOML atomically (temporary file, then rename)."""
    text = "".join(f"# {line}\n" for line in header.splitlines()) + tomli_w.dumps(params_to_dict(params))
    atomic_write(path, text)
