"""Appendix A.2 servo and the Eq. 37/38 programs as pure functions (stdlib only).

Used by triaxial.py inside YADE and importable by the tests without YADE. Everything here is
compression positive: principal stresses (sx, sy, sz) [Pa], principal strain rates
(ex, ey, ez) [1/s]; x major, y intermediate, z minor; g the integral gain [1/(Pa s)] per
step (Appendix A.2), kp the proportional gain [1/(Pa s)] (ERRATA A8).
"""
import math


def b_from_lode(lode_deg):
    """Intermediate stress ratio b from the Lode angle: tan(alpha) = sqrt(3) b / (2 - b)."""
    t = math.tan(math.radians(lode_deg))
    return 2.0 * t / (math.sqrt(3.0) + t)


def heating_rate(t, je_dot_f, accel):
    """Eq. 37: J_e-dot [1/s] ramped from 0 to je_dot_f at accel [1/s^2], then constant."""
    t1 = je_dot_f / accel
    return je_dot_f * t / t1 if t < t1 else je_dot_f


def cooling_rate(t, je_dot_0, decel):
    """Eq. 38: J_e-dot [1/s] ramped from je_dot_0 down to 0 at decel [1/s^2], then 0."""
    t1 = je_dot_0 / decel
    return je_dot_0 * (1.0 - t / t1) if t < t1 else 0.0


def required_stresses(sx, b, i1):
    """Appendix A.2: (sig_y_req, sig_z_req) for the current sig_x, target b and I1."""
    a = (i1 - sx * (1.0 + b)) / (2.0 - b)
    return b * sx + (1.0 - b) * a, a


def major_rate(ey, ez, jdot):
    """Appendix A.2: ex = (ey + ez)/2 + sqrt(3)/2 sqrt(2 jdot^2 - (ey - ez)^2).

    Exact for jdot = sqrt(e_dot:e_dot) of the deviatoric rate (ERRATA B10), since
    e_dot:e_dot = [(ex-ey)^2 + (ex-ez)^2 + (ey-ez)^2]/3; the + root compresses x (the paper's
    minus sign is YADE's tension-positive convention).
    """
    return 0.5 * (ey + ez) + 0.5 * math.sqrt(3.0) * math.sqrt(max(2.0 * jdot ** 2 - (ey - ez) ** 2, 0.0))


def difference_limit(jdot):
    """Largest |ey - ez| [1/s] major_rate can take with a real root: sqrt(2) jdot while the
    program shears (jdot > 0); none at rest (jdot = 0), where A.2 cannot hold J_e-dot = 0 and b
    together and b is held (dem/README "At rest"): the applied J_e-dot is then |ey - ez|/sqrt(2),
    the least deviatoric rate that keeps b, with ex = (ey + ez)/2."""
    return math.sqrt(2.0) * jdot if jdot > 0.0 else math.inf


def clip_difference(ey, ez, jdot):
    """Keep |ey - ez| <= difference_limit(jdot) about their mean, so that major_rate's root is real."""
    half = 0.5 * (ey - ez)
    lim = 0.5 * difference_limit(jdot)
    if abs(half) > lim:
        m = 0.5 * (ey + ez)
        half = math.copysign(lim, half)
        ey, ez = m + half, m - half
    return ey, ez


def drained_rates(sig, ey, ez, jdot, b, i1, g, kp):
    """One servo step at constant I1 and b: new applied (ex, ey, ez) and integral state (ey, ez).

    Appendix A.2's law is the integral part, eps_dot_i <- eps_dot_i + g (sig_i_req - sig_i);
    ERRATA A8: the applied rate adds a proportional part kp (sig_i_req - sig_i) [kp in
    1/(Pa s)], without which the stiff, nearly undamped packing oscillates (kp = 0 is A.2).
    """
    sx, sy, sz = sig
    sy_req, sz_req = required_stresses(sx, b, i1)
    ey_i, ez_i = clip_difference(ey + g * (sy_req - sy), ez + g * (sz_req - sz), jdot)
    ay, az = clip_difference(ey_i + kp * (sy_req - sy), ez_i + kp * (sz_req - sz), jdot)
    return (major_rate(ay, az, jdot), ay, az), (ey_i, ez_i)


def constant_volume_rates(sig, ey, ez, jdot, b, g, kp):
    """One servo step at constant volume: new applied (ex, ey, ez) and integral state (ey, ez).

    ex + ey + ez = 0, J_e-dot = jdot, b servoed on the difference d = ey - ez (integral g plus
    proportional kp, as in drained_rates). With ey = m + d/2, ez = m - d/2, ex = -2m:
    jdot^2 = 6 m^2 + d^2/2, m <= 0 (x compressed); |d| <= difference_limit(jdot).
    """
    sx, sy, sz = sig
    err = b * (sx - sz) - (sy - sz)
    lim = difference_limit(jdot)
    d_i = max(-lim, min(lim, (ey - ez) + g * err))
    d = max(-lim, min(lim, d_i + kp * err))
    m = -math.sqrt(max(jdot ** 2 - 0.5 * d ** 2, 0.0) / 6.0)
    return (-2.0 * m, m + 0.5 * d, m - 0.5 * d), (0.5 * d_i, -0.5 * d_i)
