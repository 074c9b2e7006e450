"""The Appendix A.2 servo algebra and the Eq. 37/38 programs (dem/yade_scripts/servo.py), no YADE."""
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from constitutive import tensors

_spec = importlib.util.spec_from_file_location(
    "servo", Path(__file__).resolve().parent.parent / "dem" / "yade_scripts" / "servo.py")
servo = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(servo)


def dev_norm(rates):
    """sqrt(e:e) of the deviator of diag(rates) (ERRATA B10)."""
    return tensors.J_norm(np.diag(rates))


def lode(s):
    return math.degrees(tensors.lode_angle_principal(*s))


@pytest.mark.parametrize("lode_deg,b", [(0.0, 0.0), (30.0, 0.5), (60.0, 1.0)])
def test_b_from_lode(lode_deg, b):
    assert servo.b_from_lode(lode_deg) == pytest.approx(b, abs=1e-12)


@pytest.mark.parametrize("b", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("sx", [60e3, 90e3])
def test_required_stresses_keep_I1_and_b(b, sx):
    i1 = 150e3
    sy, sz = servo.required_stresses(sx, b, i1)
    assert sx + sy + sz == pytest.approx(i1, rel=1e-12)
    assert (sy - sz) / (sx - sz) == pytest.approx(b, abs=1e-12)


@pytest.mark.parametrize("ey,ez,jdot", [(-1.0, -2.5, 10.0), (0.3, -0.1, 3.0), (-4.0, -4.0, 100.0)])
def test_major_rate_gives_the_prescribed_Je_dot(ey, ez, jdot):
    """ERRATA B10: A.2's formula is exact for Je_dot = sqrt(e_dot:e_dot); with the other reading
    (sqrt(1/2 sum (e_i - e_j)^2), i.e. sqrt(3/2) times larger) the norm would be off by sqrt(3/2)."""
    ex = servo.major_rate(ey, ez, jdot)
    assert dev_norm((ex, ey, ez)) == pytest.approx(jdot, rel=1e-12)
    assert ex >= max(ey, ez)                      # x is the most compressed axis
    q_like = math.sqrt(0.5 * ((ex - ey) ** 2 + (ex - ez) ** 2 + (ey - ez) ** 2))
    assert q_like == pytest.approx(math.sqrt(1.5) * jdot, rel=1e-12)


def test_clip_keeps_the_root_real_while_shearing():
    ey, ez = servo.clip_difference(5.0, -5.0, 1.0)
    assert ey - ez == pytest.approx(math.sqrt(2.0)) and ey + ez == pytest.approx(0.0)
    (ex, ey, ez), _ = servo.drained_rates((50e3, 50e3, 50e3), 0.0, 0.0, 0.0, 0.0, 160e3, 1e-6, 1e-3)
    assert ex == ey == ez > 0                           # I1 too low, b right: compress, isotropically


def test_at_rest_b_is_held_with_the_least_deviatoric_rate():
    """dem/README "At rest": at J_e-dot = 0 (Eq. 38 past t1) A.2 cannot hold both J_e-dot and b;
    b is held: ey - ez stays as the servo sets it (the other reading, the clip to sqrt(2) J_e-dot,
    would make the rate isotropic, ey = ez), ex is their mean and the applied J_e-dot is
    |ey - ez|/sqrt(2), the least that holds b."""
    assert servo.clip_difference(3.0, 1.0, 0.0) == (3.0, 1.0)
    sig = (80e3, 30e3, 40e3)                            # compression (b = 0) with sig_y < sig_z
    (ex, ey, ez), (iy, iz) = servo.drained_rates(sig, 0.0, 0.0, 0.0, 0.0, 150e3, 1e-6, 1e-5)
    assert ey > ez                                      # y compressed more than z: restores sig_y = sig_z
    assert ex == pytest.approx(0.5 * (ey + ez), rel=1e-12)
    assert dev_norm((ex, ey, ez)) == pytest.approx(abs(ey - ez) / math.sqrt(2.0), rel=1e-12)
    assert iy - iz == pytest.approx(1e-6 * 10e3, rel=1e-12)   # integral state not clipped either


def test_kp_zero_is_appendix_A2():
    """With kp = 0 the step is A.2's integral law exactly; kp adds kp * error to the applied rate."""
    sig, b, i1, g = (70e3, 45e3, 40e3), 0.0, 150e3, 1e-6
    sy_req, sz_req = servo.required_stresses(sig[0], b, i1)
    (ex, ey, ez), (iy, iz) = servo.drained_rates(sig, -1.0, -1.2, 10.0, b, i1, g, 0.0)
    assert (ey, ez) == (iy, iz) == (-1.0 + g * (sy_req - sig[1]), -1.2 + g * (sz_req - sig[2]))
    assert ex == servo.major_rate(ey, ez, 10.0)
    (_, ey2, ez2), (iy2, iz2) = servo.drained_rates(sig, -1.0, -1.2, 10.0, b, i1, g, 1e-5)
    assert (iy2, iz2) == (iy, iz)
    assert ey2 - iy2 == pytest.approx(1e-5 * (sy_req - sig[1])) and ez2 - iz2 == pytest.approx(1e-5 * (sz_req - sig[2]))


@pytest.mark.parametrize("lode_deg", [0.0, 30.0, 60.0])
def test_drained_servo_converges_on_a_viscoelastic_toy(lode_deg):
    """A toy material (per axis: elastic K plus a viscous c eps_dot, deviatoric stresses relaxing
    toward the mean) under the servo: the integral law settles on I1 and the Lode angle, and
    the prescribed Je_dot holds at every step. (The pure-integral law of A.2 needs the
    material's viscosity to damp it: with c = 0 the mean stress would oscillate forever.)"""
    b, i1, g, dt, k, jdot = servo.b_from_lode(lode_deg), 150e3, 1e-6, 4.7e-7, 5e7, 10.0
    c = k * dt * 200
    elastic, rates, ey, ez = np.full(3, 50e3), np.zeros(3), 0.0, 0.0
    for _ in range(20000):
        sig = elastic + c * rates
        (ex, ey_a, ez_a), (ey, ez) = servo.drained_rates(tuple(sig), ey, ez, jdot, b, i1, g, 0.0)
        assert dev_norm((ex, ey_a, ez_a)) == pytest.approx(jdot, rel=1e-9)
        rates = np.array([ex, ey_a, ez_a])
        elastic = elastic + k * dt * rates
        elastic = elastic - 2e-3 * (elastic - elastic.mean())
    sig = elastic + c * rates
    assert sig.sum() == pytest.approx(i1, rel=1e-6)
    assert lode(sig) == pytest.approx(lode_deg, abs=1e-4)


def test_constant_volume_rates():
    for d0, b in ((0.0, 0.0), (1.0, 0.5), (-3.0, 1.0)):
        (ex, ey, ez), _ = servo.constant_volume_rates((90e3, 40e3, 30e3), d0 / 2, -d0 / 2, 10.0, b, 1e-6, 1e-5)
        assert ex + ey + ez == pytest.approx(0.0, abs=1e-12)
        assert dev_norm((ex, ey, ez)) == pytest.approx(10.0, rel=1e-12)
        assert ex > 0


def test_programs_eq37_eq38():
    assert servo.heating_rate(0.0, 10.0, 1e6) == 0.0
    assert servo.heating_rate(5e-6, 10.0, 1e6) == pytest.approx(5.0)          # t1 = 1e-5 s
    assert servo.heating_rate(1e-3, 10.0, 1e6) == 10.0
    assert servo.cooling_rate(0.0, 100.0, 1e4) == 100.0
    assert servo.cooling_rate(5e-3, 100.0, 1e4) == pytest.approx(50.0)        # t1 = 1e-2 s
    assert servo.cooling_rate(2e-2, 100.0, 1e4) == 0.0
