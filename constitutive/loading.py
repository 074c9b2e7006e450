"""The loadings of the element tests (Section 5): J_e-dot programs (Eqs. 37, 38), the
constraints of a principal mixed-control step, the two controls of the paper and its heating
(Table 4) and cooling (Table 5) tests.

Loading stays principal (x major, y intermediate, z minor; no shear strain): the unknowns of
a step are the three principal strain increments, fixed by three constraints, each a
residual of (deps, sigma) at the end of the step, as matmodlab2 does for component control:
a strain component or a stress component may be prescribed, and so may an invariant
(I1 of the total stress, its Lode angle, the deviatoric strain rate J_e-dot of Eq. 37/38, the
volume). `constitutive.mixed_step` solves a step under them; `constitutive.driver` runs a test.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from constitutive import step_loop
from constitutive import step_solver as ss

DEG = math.pi / 180.0


# --- J_e-dot programs (Eqs. 37, 38) ---------------------------------------------------------


@dataclass(frozen=True)
class RateProgram:
    """Piecewise-linear J_e-dot(t) [1/s] through knots (t_i [s], rate_i), constant after the
    last knot; t = 0 at the start of the test."""

    knots: tuple[tuple[float, float], ...]

    def __post_init__(self):
        ts = [t for t, _ in self.knots]
        if not self.knots or ts[0] != 0.0 or any(b <= a for a, b in zip(ts, ts[1:])):
            raise ValueError(f"knots must start at t = 0 and increase: {self.knots}")
        if any(not (math.isfinite(r) and r >= 0.0) for _, r in self.knots):
            raise ValueError(f"rates must be finite and >= 0: {self.knots}")

    @classmethod
    def heating(cls, Je_dot_f: float, accel: float) -> "RateProgram":
        """Eq. 37: J_e-dot = (Je_dot_f / t1) t up to t1 = Je_dot_f / accel, then Je_dot_f."""
        return cls(((0.0, 0.0), (Je_dot_f / accel, Je_dot_f)))

    @classmethod
    def cooling(cls, Je_dot_0: float, decel: float) -> "RateProgram":
        """Eq. 38: J_e-dot = Je_dot_0 (1 - t/t1) up to t1 = Je_dot_0 / decel, then 0."""
        return cls(((0.0, Je_dot_0), (Je_dot_0 / decel, 0.0)))

    @property
    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The knots as the compiled kernels take them: (t_i [s], rate_i [1/s])."""
        kt, kr = zip(*self.knots)
        return np.array(kt, dtype=float), np.array(kr, dtype=float)

    def rate(self, t: float) -> float:
        """J_e-dot at t, with np.interp's arithmetic (`step_loop.program_rate`)."""
        return float(step_loop.program_rate(*self.arrays, float(t)))

    def increment(self, t0: float, t1: float) -> float:
        """Exact integral of J_e-dot over [t0, t1] (the rate is linear between knots)."""
        return float(step_loop.program_increment(*self.arrays, float(t0), float(t1)))


# --- constraints ------------------------------------------------------------------------------
# Each constraint is a residual of the principal strain increments and the end-of-step total
# stress, evaluated by the compiled step solver (`step_solver`, which writes them out) from
# its row (kind, a, b, c).


@dataclass(frozen=True)
class StressComponent:
    """sigma_i = value [Pa] (i = 0, 1, 2 for x, y, z); residual relative to `scale` [Pa]."""

    i: int
    value: float
    scale: float

    def row(self):
        return (ss.STRESS, self.i, self.value, self.scale)


@dataclass(frozen=True)
class StrainRate:
    """eps-dot_i = rate [1/s] (i = 0, 1, 2)."""

    i: int
    rate: float

    def row(self):
        return (ss.STRAIN_RATE, self.i, self.rate, 0.0)


@dataclass(frozen=True)
class MeanStress:
    """I1 of the total stress = I1 [Pa]."""

    I1: float

    def row(self):
        return (ss.MEAN_STRESS, self.I1, 0.0, 0.0)


@dataclass(frozen=True)
class LodeAngle:
    """Lode angle of the total stress = alpha [rad], written linearly in sigma:
    sqrt(3)(s_y - s_z) cos(alpha) - (2 s_x - s_y - s_z) sin(alpha) = 0 (DESIGN definition,
    with 2 s_x - s_y - s_z > 0); residual relative to `scale` [Pa]."""

    alpha: float
    scale: float

    def row(self):
        return (ss.LODE, self.alpha, self.scale, 0.0)


@dataclass(frozen=True)
class DeviatoricRate:
    """|dev deps| = dJ, the increment of J_e-dot's program over the step (Eq. 37/38)."""

    def row(self):
        return (ss.DEV_RATE, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Isochoric:
    """tr deps = 0 (constant volume)."""

    def row(self):
        return (ss.ISOCHORIC, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class EqualStrain:
    """deps_i = deps_j (with J_e-dot = 0 only isotropic strain increments remain)."""

    i: int
    j: int

    def row(self):
        return (ss.EQUAL, self.i, self.j, 0.0)


@dataclass(frozen=True)
class Control:
    """Three constraints while shearing (dJ > 0) and three at rest (dJ = 0)."""

    moving: tuple
    rest: tuple

    def __post_init__(self):
        if len(self.moving) != 3 or len(self.rest) != 3:
            raise ValueError("a principal test needs three constraints per phase")

    @classmethod
    def drained(cls, I1: float, lode_deg: float) -> "Control":
        """Constant I1 [Pa] and Lode angle of the total stress, J_e-dot prescribed."""
        return cls((MeanStress(I1), LodeAngle(lode_deg * DEG, I1), DeviatoricRate()),
                   (MeanStress(I1), EqualStrain(0, 1), EqualStrain(1, 2)))

    @classmethod
    def constant_volume(cls, I1_scale: float, lode_deg: float) -> "Control":
        """Constant volume and Lode angle of the total stress, J_e-dot prescribed."""
        return cls((Isochoric(), LodeAngle(lode_deg * DEG, I1_scale), DeviatoricRate()),
                   (Isochoric(), EqualStrain(0, 1), EqualStrain(1, 2)))


# --- the paper's tests (Tables 4, 5) ----------------------------------------------------------


CONTROLS = ("drained", "constant_volume")


@dataclass(frozen=True)
class Heating:
    """A heating test (Table 4): isotropic start at e0 [-] under I1 [Pa]; Lode angle
    lode_deg [deg]; control "drained" (constant I1) or "constant_volume"; J_e-dot by Eq. 37
    up to Je_dot_f [1/s] at accel [1/s^2]; ends at J_e = Je_end [-]."""

    e0: float
    I1: float
    lode_deg: float
    control: str
    Je_dot_f: float
    accel: float
    Je_end: float

    def __post_init__(self):
        if self.control not in CONTROLS:
            raise ValueError(f"control = {self.control!r}; allowed: {', '.join(CONTROLS)}")
        for name, lo in (("e0", 0.0), ("I1", 0.0), ("Je_dot_f", 0.0), ("accel", 0.0), ("Je_end", 0.0)):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > lo):
                raise ValueError(f"{name} = {v!r} must be finite and > {lo}")
        if not 0.0 <= self.lode_deg <= 60.0:
            raise ValueError(f"lode_deg = {self.lode_deg!r} must lie in [0, 60]")

    def control_spec(self) -> Control:
        if self.control == "drained":
            return Control.drained(self.I1, self.lode_deg)
        return Control.constant_volume(self.I1, self.lode_deg)


@dataclass(frozen=True)
class Cooling:
    """A cooling test (Table 5): from the end state of `heating`, J_e-dot by Eq. 38 from
    Je_dot_0 [1/s] (default: the heating's Je_dot_f) to 0 at decel [1/s^2], then rest_time [s]
    at rest; same control, I1 and Lode angle as the heating test."""

    heating: Heating
    decel: float
    rest_time: float
    Je_dot_0: float | None = None

    def __post_init__(self):
        if self.Je_dot_0 is None:
            object.__setattr__(self, "Je_dot_0", self.heating.Je_dot_f)
        for name in ("decel", "Je_dot_0"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} = {v!r} must be finite and > 0")
        if not (math.isfinite(self.rest_time) and self.rest_time >= 0.0):
            raise ValueError(f"rest_time = {self.rest_time!r} must be finite and >= 0")

    @property
    def t1(self) -> float:
        """End of the deceleration [s] (Eq. 38)."""
        return self.Je_dot_0 / self.decel
