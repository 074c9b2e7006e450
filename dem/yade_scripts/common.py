"""Shared pieces of the YADE scripts: spec loading, contact law, engines, friction, progress.

Run inside YADE (`yade -n -j1 -x script.py SPEC.json`): imports yade, numpy and stdlib only.
Every parameter comes from the JSON spec written by pipeline/dem_run.py; nothing here knows
a path. Units SI. Inside these scripts YADE's sign convention holds (tension positive);
measure.py is the one place that converts to compression positive.
"""
import json
import math
import os
import sys
import time

from yade import *  # noqa: F401,F403  (engines, Vector3, Matrix3, O)
from yade import utils

SCRIPT_VERSION = 2   # 2: FrictViscoMat contact law (was ViscElMat)


def load_spec():
    """Read the JSON spec named by the first script argument."""
    if len(sys.argv) < 2:
        raise SystemExit("usage: yade -n -j1 -x SCRIPT.py SPEC.json")
    with open(sys.argv[1]) as f:
        return json.load(f)


def write_json(path, data):
    """Write JSON atomically (temp file then rename)."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1, sort_keys=True)
    os.replace(tmp, path)


def progress(**kw):
    """One machine-readable progress line on stdout (parsed by pipeline/dem_run.py)."""
    print("PHASEBENCH " + json.dumps(kw, sort_keys=True), flush=True)


# The contact law (Appendix A; YADE_NOTES "Contact law"): a linear spring-dashpot in the normal
# direction and a linear spring with a Coulomb slider in the tangential one. FrictViscoMat's law
# is periodic-invariant (its ScGeom increment takes the image of body 2 at v2 + shiftVel), which
# ViscElMat's is not in a deforming cell (dem/README "Contact law"). make_material and
# build_engines set it up; contact_record reads back what the scene holds.


def damping_ratio(eps_n):
    """Fraction of critical damping beta_n [-] of a linear spring-dashpot contact whose normal
    restitution is eps_n: eps_n = exp(-pi beta / sqrt(1 - beta^2)), so
    beta = -ln(eps_n) / sqrt(pi^2 + ln(eps_n)^2) (0.03351 for eps_n = 0.9). YADE's FrictViscoPhys
    takes cn = beta_n cn_crit with cn_crit = 2 sqrt(m* kn), m* the reduced mass."""
    ln_e = math.log(eps_n)
    return -ln_e / math.sqrt(math.pi ** 2 + ln_e ** 2)


def make_material(micro, dem, friction):
    """FrictViscoMat of Table A1 (ERRATA A4: ks = kt_kn * kn; A5: kn = E_p R per contact).

    With `young` and `poisson` YADE sets kn = 2 E R per sphere, combined in series (E R for
    equal spheres), ks = poisson * kn; the normal dashpot cn = betan cn_crit gives the
    restitution eps_n (damping_ratio); no tangential viscosity.
    """
    return FrictViscoMat(young=micro["E_p"], poisson=dem["kt_kn"],
                         betan=damping_ratio(micro["eps_n"]),
                         frictionAngle=math.atan(friction), density=micro["rho_p"], label="grain")


def contact_constants(micro, dem):
    """kn, ks [N/m] per contact of two equal spheres (ERRATA A4, A5) and the mass [kg]."""
    r = 0.5 * micro["d"]
    kn = micro["E_p"] * r          # ERRATA A5: (2 E r) in series with (2 E r)
    ks = dem["kt_kn"] * kn         # ERRATA A4
    mass = micro["rho_p"] * 4.0 / 3.0 * math.pi * r ** 3
    return kn, ks, mass


def contact_record(micro, dem):
    """The contact law as the run used it: kn, ks [N/m], cn [N s/m] and mu [-] read from the
    physics of a real contact (None without one), beside the values Table A1 implies; the law
    named from the scene's material and InteractionLoop functors."""
    kn, ks, mass = contact_constants(micro, dem)
    loop = next(e for e in O.engines if isinstance(e, InteractionLoop))
    law = [type(O.materials[0]).__name__, type(loop.physDispatcher.functors[0]).__name__,
           type(loop.lawDispatcher.functors[0]).__name__]
    phys = next((i.phys for i in O.interactions if i.isReal), None)
    beta = damping_ratio(micro["eps_n"])
    read = (lambda name: float(getattr(phys, name))) if phys is not None else (lambda name: None)
    return {"law": "/".join(law), "kn": read("kn"), "ks": read("ks"), "cn": read("cn"),
            "mu": read("tangensOfFrictionAngle"), "betan": beta,
            "kn_expected": kn, "ks_expected": ks,
            "cn_expected": beta * 2.0 * math.sqrt(0.5 * mass * kn), "eps_n": micro["eps_n"],
            "note": "ERRATA A5: kn = E_p*R per contact (YADE: 2 E R per sphere in series); the "
                    "kinetic theory's E = kn/d; ERRATA A4: ks = kt_kn*kn; cn = betan 2 sqrt(m* kn)"}


def set_friction(mu):
    """Set the friction coefficient for new and existing contacts (Ip2 never updates old ones)."""
    for m in O.materials:
        m.frictionAngle = math.atan(mu)
    for i in O.interactions:
        if i.isReal:
            i.phys.tangensOfFrictionAngle = mu


def build_engines(damping, extra):
    """The engine list: contacts with the FrictViscoMat law, `extra` (PyRunners...), Newton last.

    Newton's `damping` is Cundall's non-viscous damping: used only while preparing
    specimens; 0 for every test (the contact viscosity alone dissipates).
    The new integrator inherits the old one's prevVelGrad: Newton adds (velGrad -
    prevVelGrad) * pos to every velocity, so a velGrad jump is a homogeneous acceleration
    that leaves the fluctuating velocities unchanged; a fresh integrator (prevVelGrad = 0)
    under a nonzero velGrad would add the affine field a second time.
    """
    prev = [e.prevVelGrad for e in O.engines if isinstance(e, NewtonIntegrator)]
    newton = NewtonIntegrator(damping=damping, label="newton")
    if prev:
        newton.prevVelGrad = prev[0]
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb()], allowBiggerThanPeriod=False),
        InteractionLoop([Ig2_Sphere_Sphere_ScGeom()],
                        [Ip2_FrictViscoMat_FrictViscoMat_FrictViscoPhys()],
                        [Law2_ScGeom_FrictViscoPhys_CundallStrackVisco()]),
    ] + list(extra) + [newton]


def set_rotations(free):
    """ERRATA A7: particles free to rotate (default) or rotations blocked."""
    for b in O.bodies:
        b.state.blockedDOFs = "" if free else "XYZ"


def set_time_step(dem):
    """ERRATA A8: dt a fixed fraction of YADE's P-wave critical step."""
    O.dt = dem["dt_fraction"] * utils.PWaveTimeStep()
    return O.dt


def yade_version():
    import yade.config
    return str(yade.config.version)


class Clock:
    """Wall time and rate of progress for progress lines."""

    def __init__(self):
        self.t0 = time.time()

    def elapsed(self):
        return time.time() - self.t0
