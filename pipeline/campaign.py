"""campaign.toml -> typed, validated tests and presets. The only parser of that file.

Every key is checked (type and range) and unknown keys are rejected with one line naming the
file, the table and the allowed keys. One test definition serves the DEM and the model.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import get_type_hints

from constitutive.params import Micro, ParamsError, read_toml, section_from_dict
from pipeline.errors import UserError

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CAMPAIGN = ROOT / "campaign.toml"


class CampaignError(UserError):
    """campaign.toml, or a name looked up in it, is wrong."""


@dataclass(frozen=True)
class DemNumerics:
    """DEM numerics shared by every preset (ERRATA A4, A5, A7, A8).

    kt_kn [-] tangential/normal stiffness (A4); rotations: particles free to rotate (A7);
    dt_fraction [-] of PWaveTimeStep (A8); gain [1/(Pa s)] servo gain g of Appendix A.2 (A8);
    unbalanced_tol [-] static criterion of A.1; prep_strain_rate [1/s] of A.1 stage III;
    output_dJe [-] output interval in J_e while shearing; output_dt [s] at rest;
    checkpoint_every [steps]; servo_sample_every [steps]: the servo acts every step on the total
    stress measured every servo_sample_every steps (sample and hold; 1 = measured every step).
    """

    kt_kn: float
    rotations: bool
    dt_fraction: float
    gain: float
    unbalanced_tol: float
    prep_strain_rate: float
    output_dJe: float
    output_dt: float
    checkpoint_every: int
    servo_sample_every: int
    # -- specimen preparation (dem/yade_scripts/prepare.py) --
    # prep_nu0 [-] solid fraction of the initial cloud; prep_fast_rate [1/s] damped compression
    # of the gas up to solid fraction prep_nu_switch [-]; then the specimen's prep_rate up to
    # I1 = prep_I1 [Pa] (A.1 stage II, 15 kPa).
    prep_nu0: float
    prep_fast_rate: float
    prep_nu_switch: float
    prep_I1: float
    # gain_p [1/(Pa s)]: proportional part of the servo (ERRATA A8; 0 is Appendix A.2's law)
    gain_p: float

    def __post_init__(self):
        _range("dem.kt_kn", self.kt_kn, 0.0, 1.0, lo_open=True)
        _range("dem.dt_fraction", self.dt_fraction, 0.0, 1.0, lo_open=True)
        _range("dem.gain", self.gain, 0.0, 1e3)
        _range("dem.unbalanced_tol", self.unbalanced_tol, 0.0, 1.0, lo_open=True)
        _range("dem.prep_strain_rate", self.prep_strain_rate, 0.0, 1e3, lo_open=True)
        _range("dem.output_dJe", self.output_dJe, 0.0, 0.1, lo_open=True)
        _range("dem.output_dt", self.output_dt, 0.0, 1.0, lo_open=True)
        _range("dem.checkpoint_every", self.checkpoint_every, 1, 10**9)
        _range("dem.servo_sample_every", self.servo_sample_every, 1, 1000)
        if self.checkpoint_every % self.servo_sample_every:
            raise CampaignError(f"dem.checkpoint_every ({self.checkpoint_every}) must be a multiple of "
                                f"dem.servo_sample_every ({self.servo_sample_every})")
        _range("dem.prep_nu0", self.prep_nu0, 0.0, 0.4, lo_open=True)
        _range("dem.prep_fast_rate", self.prep_fast_rate, 0.0, 1e3, lo_open=True)
        _range("dem.prep_nu_switch", self.prep_nu_switch, self.prep_nu0, 0.6)
        _range("dem.prep_I1", self.prep_I1, 0.0, 1e8, lo_open=True)
        _range("dem.gain_p", self.gain_p, 0.0, 1e3)


@dataclass(frozen=True)
class Preset:
    """A specimen size: n_particles spheres, generated with `seed`.

    Je_end_scale [-] shortens the heating tests of a preset (Je_end times it; 1 for real runs,
    < 1 only to keep the tiny preset's tests short).
    """

    name: str
    n_particles: int
    seed: int
    Je_end_scale: float

    def __post_init__(self):
        _range(f"presets.{self.name}.n_particles", self.n_particles, 10, 10**6)
        _range(f"presets.{self.name}.seed", self.seed, 0, 2**31 - 1)
        _range(f"presets.{self.name}.Je_end_scale", self.Je_end_scale, 0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class Specimen:
    """Appendix A.1: prepared with friction prep_friction [-] compressed at prep_rate [1/s]
    (stage II) to 15 kPa, held there by an isotropic servo whose rate is at most prep_hold_rate
    [1/s] until static, under Cundall damping prep_damping [-] (every preparation stage; none
    while shearing), consolidated to I1 [Pa]. prep_rate, prep_hold_rate and prep_damping are
    the knobs that set e0 (dem/README.md records the trials).

    e0 [-] is the paper's initial void ratio: the DEM's target and the model's initial state.
    """

    name: str
    prep_friction: float
    prep_rate: float
    prep_hold_rate: float
    prep_damping: float
    I1: float
    e0: float

    def __post_init__(self):
        _range(f"specimens.{self.name}.prep_friction", self.prep_friction, 0.0, 1.0)
        _range(f"specimens.{self.name}.prep_rate", self.prep_rate, 0.0, 1e3, lo_open=True)
        _range(f"specimens.{self.name}.prep_hold_rate", self.prep_hold_rate, 0.0, 1e3, lo_open=True)
        _range(f"specimens.{self.name}.prep_damping", self.prep_damping, 0.0, 1.0, hi_open=True)
        _range(f"specimens.{self.name}.I1", self.I1, 0.0, 1e8, lo_open=True)
        _range(f"specimens.{self.name}.e0", self.e0, 0.3, 2.0)


@dataclass(frozen=True)
class Heating:
    """Heating test (Eq. 37): J_e-dot from 0 to Je_dot_f [1/s] at accel [1/s^2], until Je_end.

    control "drained": constant I1 (the specimen's) and Lode angle lode_deg [deg];
    "constant_volume": tr(eps) = 0 and constant Lode angle. stop_when_steady ends the DEM run
    once J_s, e and T are steady (Fig. 1 sweep). Je_max [-] (optional, >= Je_end): the DEM run
    goes on past Je_end until it is steady by that criterion, at J_e = Je_max at the latest (a
    paper test whose end is not yet steady); None ends it at Je_end. The model runs to Je_end.
    """

    name: str
    specimen: Specimen
    lode_deg: float
    control: str
    Je_dot_f: float
    accel: float
    Je_end: float
    stop_when_steady: bool
    groups: tuple[str, ...]
    Je_max: float | None = None

    kind = "heating"

    def __post_init__(self):
        w = f"tests.{self.name}"
        _range(f"{w}.lode_deg", self.lode_deg, 0.0, 60.0)
        if self.control not in CONTROLS:
            raise CampaignError(f"{w}.control = {self.control!r}; allowed: {', '.join(CONTROLS)}")
        _range(f"{w}.Je_dot_f", self.Je_dot_f, 0.0, 1e4, lo_open=True)
        _range(f"{w}.accel", self.accel, 0.0, 1e12, lo_open=True)
        _range(f"{w}.Je_end", self.Je_end, 0.0, 10.0, lo_open=True)
        if self.Je_max is not None:
            _range(f"{w}.Je_max", self.Je_max, self.Je_end, 10.0)

    @property
    def I1(self) -> float:
        """Mean-stress target I1 [Pa] (the specimen's consolidation pressure)."""
        return self.specimen.I1

    def dem_overrides(self) -> dict:
        """The [dem] values this test sets for its own DEM run: none (Cooling.output_dt)."""
        return {}

    @property
    def t1(self) -> float:
        """End of the ramp of Eq. 37 [s]."""
        return self.Je_dot_f / self.accel


@dataclass(frozen=True)
class Cooling:
    """Cooling test (Eq. 38): from the end state of `source`, J_e-dot from source.Je_dot_f to 0
    at decel [1/s^2], then at rest for rest_time [s]. Same control and Lode angle as source.

    output_dt [s]: this test's DEM rows at least every output_dt (arrest and rest), in place of
    [dem].output_dt; None (the key absent) keeps [dem]'s. An arrest within 1e-4 s resolidifies
    over ~2e-4 s, which [dem].output_dt = 2e-4 s does not resolve (dem/README "Output").
    """

    name: str
    source: Heating
    decel: float
    rest_time: float
    groups: tuple[str, ...]
    output_dt: float | None = None

    kind = "cooling"

    def __post_init__(self):
        _range(f"tests.{self.name}.decel", self.decel, 0.0, 1e12, lo_open=True)
        _range(f"tests.{self.name}.rest_time", self.rest_time, 0.0, 10.0)
        if self.output_dt is not None:
            _range(f"tests.{self.name}.output_dt", self.output_dt, 0.0, 1.0, lo_open=True)

    def dem_overrides(self) -> dict:
        """The [dem] values this test sets for its own DEM run."""
        return {} if self.output_dt is None else {"output_dt": self.output_dt}

    @property
    def Je_dot_0(self) -> float:
        """Initial deviatoric strain rate [1/s]: the source's final one."""
        return self.source.Je_dot_f

    @property
    def t1(self) -> float:
        """Arrest time of Eq. 38 [s]."""
        return self.Je_dot_0 / self.decel

    @property
    def specimen(self) -> Specimen:
        return self.source.specimen

    @property
    def lode_deg(self) -> float:
        return self.source.lode_deg

    @property
    def control(self) -> str:
        return self.source.control

    @property
    def I1(self) -> float:
        return self.source.I1


CONTROLS = ("drained", "constant_volume")
Test = Heating | Cooling


@dataclass(frozen=True)
class Campaign:
    """Everything in campaign.toml, typed. Look names up with test() and preset()."""

    path: Path
    micro: Micro
    dem: DemNumerics
    presets: dict[str, Preset]
    specimens: dict[str, Specimen]
    tests: dict[str, Test]

    def test(self, name: str) -> Test:
        """The test called `name`; CampaignError lists the known ones otherwise."""
        try:
            return self.tests[name]
        except KeyError:
            raise CampaignError(f"unknown test {name!r} in {self.path}; known: {', '.join(self.tests)}") from None

    def preset(self, name: str) -> Preset:
        """The preset called `name`; CampaignError lists the known ones otherwise."""
        try:
            return self.presets[name]
        except KeyError:
            raise CampaignError(f"unknown preset {name!r} in {self.path}; known: {', '.join(self.presets)}") from None

    def in_group(self, group: str) -> list[Test]:
        """Tests tagged with `group`, in file order."""
        return [t for t in self.tests.values() if group in t.groups]


def started_at(test: Heating | Cooling, e0: float) -> Heating | Cooling:
    """`test` with its specimen (a cooling test: its source's) at the initial void ratio e0 [-]:
    the model started from a reference's measured initial state instead of the paper's e0
    (our DEM specimens miss it: dem/README.md, "Specimen preparation")."""
    if isinstance(test, Cooling):
        return dataclasses.replace(test, source=started_at(test.source, e0))
    return dataclasses.replace(test, specimen=dataclasses.replace(test.specimen, e0=float(e0)))


def specimens_started_at(campaign: Campaign, e0: dict) -> Campaign:
    """The campaign with every test on specimen s (a cooling test through its source) started
    at e0[s] [-] (`started_at`); specimens not in e0 keep theirs."""
    tests = {}
    for name, t in campaign.tests.items():
        if isinstance(t, Heating):
            tests[name] = started_at(t, e0[t.specimen.name]) if t.specimen.name in e0 else t
    for name, t in campaign.tests.items():
        if isinstance(t, Cooling):
            tests[name] = dataclasses.replace(t, source=tests[t.source.name])
    return dataclasses.replace(campaign, tests={n: tests[n] for n in campaign.tests})


def measured_start(campaign: Campaign, tables: dict) -> tuple[Campaign, dict]:
    """The campaign with each specimen's e0 replaced by the DEM's (the first row of its heating
    tests), so that the model starts where the DEM did; and {specimen: (campaign e0, DEM e0)}
    of those replaced. A specimen without DEM table keeps e0."""
    measured = {}
    for name, t in campaign.tests.items():
        if isinstance(t, Heating) and name in tables:
            measured.setdefault(t.specimen.name, (t.specimen.e0, float(tables[name]["e"][0])))
    return specimens_started_at(campaign, {s: v[1] for s, v in measured.items()}), measured


def _range(name, value, lo, hi, *, lo_open=False, hi_open=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
    if not ok:
        raise CampaignError(
            f"{name} = {value!r} is out of range {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
        )


def _typed(where: str, table: dict, spec: dict[str, type], optional: dict | None = None) -> dict:
    """Check keys (no unknown, none missing unless optional) and their types; return values."""
    optional = optional or {}
    if not isinstance(table, dict):
        raise CampaignError(f"{where} must be a table")
    allowed = list(spec) + list(optional)
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise CampaignError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(allowed)}")
    out = {}
    for key, typ in spec.items():
        if key not in table and key not in optional:
            raise CampaignError(f"{where}: missing key {key!r}")
        value = table.get(key, optional.get(key))
        if key not in table and value is None:  # an optional key absent, with no default value
            out[key] = None
            continue
        if typ is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if typ is tuple:
            if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
                raise CampaignError(f"{where}.{key} must be a list of strings, got {value!r}")
            value = tuple(value)
        elif not isinstance(value, typ) or (typ is int and isinstance(value, bool)):
            raise CampaignError(f"{where}.{key} must be {typ.__name__}, got {value!r}")
        out[key] = value
    return out


def _spec_of(cls) -> dict[str, type]:
    """Field name -> type of a flat dataclass, `name` excluded (it is the table's key)."""
    hints = get_type_hints(cls)
    return {f.name: hints[f.name] for f in fields(cls) if f.name != "name"}


_HEATING = {"kind": str, "specimen": str, "lode_deg": float, "control": str, "Je_dot_f": float,
            "accel": float, "Je_end": float, "stop_when_steady": bool, "groups": tuple, "Je_max": float}
_COOLING = {"kind": str, "from": str, "decel": float, "rest_time": float, "groups": tuple, "output_dt": float}


def _parse(path: Path, data: dict) -> Campaign:
    top = {"micro", "dem", "presets", "specimens", "tests"}
    unknown = sorted(set(data) - top)
    if unknown:
        raise CampaignError(f"{path}: unknown table(s) {', '.join(unknown)}; allowed: {', '.join(sorted(top))}")
    for t in top:
        if t not in data:
            raise CampaignError(f"{path}: missing table [{t}]")
    try:
        micro = section_from_dict(Micro, data["micro"], f"{path} [micro]")
    except ParamsError as exc:
        raise CampaignError(str(exc)) from None
    dem = DemNumerics(**_typed(f"{path} [dem]", data["dem"], _spec_of(DemNumerics)))
    preset_spec = _spec_of(Preset)
    presets = {n: Preset(name=n, **_typed(f"{path} [presets.{n}]", t, preset_spec)) for n, t in data["presets"].items()}
    spec_spec = _spec_of(Specimen)
    specimens = {n: Specimen(name=n, **_typed(f"{path} [specimens.{n}]", t, spec_spec))
                 for n, t in data["specimens"].items()}
    tests: dict[str, Test] = {}
    raw = data["tests"]
    for name, t in raw.items():  # heating first: cooling tests refer to them
        if isinstance(t, dict) and t.get("kind") == "heating":
            v = _typed(f"{path} [tests.{name}]", t, _HEATING, optional={"stop_when_steady": False, "Je_max": None})
            v.pop("kind")
            if v["specimen"] not in specimens:
                raise CampaignError(f"{path} [tests.{name}]: unknown specimen {v['specimen']!r}; "
                                    f"known: {', '.join(specimens)}")
            v["specimen"] = specimens[v["specimen"]]
            tests[name] = Heating(name=name, **v)
    for name, t in raw.items():
        kind = t.get("kind") if isinstance(t, dict) else None
        if kind == "heating":
            continue
        if kind != "cooling":
            raise CampaignError(f"{path} [tests.{name}]: kind = {kind!r}; allowed: heating, cooling")
        v = _typed(f"{path} [tests.{name}]", t, _COOLING, optional={"output_dt": None})
        source = tests.get(v.pop("from"))
        if not isinstance(source, Heating):
            raise CampaignError(f"{path} [tests.{name}]: 'from' must name a heating test; known: "
                                + ", ".join(n for n, x in tests.items() if isinstance(x, Heating)))
        v.pop("kind")
        tests[name] = Cooling(name=name, source=source, **v)
    tests = {n: tests[n] for n in raw}  # file order
    return Campaign(path=path, micro=micro, dem=dem, presets=presets, specimens=specimens, tests=tests)


def load_campaign(path: str | Path | None = None) -> Campaign:
    """Parse and validate campaign.toml (default: the repository's)."""
    path = Path(path) if path is not None else DEFAULT_CAMPAIGN
    return _parse(path, read_toml(path, "campaign file", CampaignError))
