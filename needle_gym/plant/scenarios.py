"""Named scenarios: every value of the plant's uncertainty, and which of them the paper does not give.

``needle_gym.list_scenarios()`` returns the names; ``get_scenario(name)`` the frozen :class:`Scenario`;
``get_scenario(name).describe()`` prints every value with its source (``paper`` or ``assumed``).

The paper (sec. 4) gives: start state s0 = [-3 mm, 4 deg, 15 deg], dt = 0.05 s, k = 1/122 mm^-1,
R = 0.02 (read as mm^2, MODEL.md O1), curvature "random fluctuation" of +/-2 % and +/-5 % (Table 1), noise
statistics deviating by +/-5 % and +/-10 % (Table 2), both at +/-5 % (Table 3), and no uncertainty (Table 4).
It does not give how the curvature fluctuation varies in time; our paper scenarios read it as one constant
uniform offset per run (a slow, physically plausible tissue mismatch), and REPRODUCTION.md sweeps the other
readings (a new value every step, a slow drift). The harder scenarios take their values from the real-world
ranges in MODEL.md "Scenarios": ultrasound noise sd 0.4 mm (R = 0.16 mm^2), layers changing curvature by -25 %..+75 %.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from needle_gym.plant.curvature import (
    ConstantOffset,
    CurvatureModel,
    Drift,
    LogUniformRadius,
    Nominal,
    PerStep,
    Scaled,
    TissueLayers,
)
from needle_gym.plant.kinematics import K_NOMINAL
from needle_gym.plant.ultrasound import Ultrasound

__all__ = ["Scenario", "SCENARIOS", "get_scenario", "list_scenarios", "scenario_from_arg", "scenario_to_dict",
           "PAPER_START"]

#: the longest episode a scenario may set, s (an hour of insertion at 1 mm/s)
MAX_HORIZON = 3600.0
#: The paper's start state [x (mm), beta (rad), gamma (rad)] (sec. 4).
PAPER_START = (-3.0, math.radians(4.0), math.radians(15.0))


@dataclass(frozen=True)
class Scenario:
    """One complete setting of the plant's uncertainty.

    Attributes:
        name: the preset's id.
        description: one line for humans.
        kappa: nominal curvature (1/mm) — what controllers and filters are told.
        curvature: curvature model (:mod:`needle_gym.plant.curvature`) giving the true k'.
        noise: the sensor (:class:`~needle_gym.plant.ultrasound.Ultrasound`): the measurement model, and the ``hx`` and
            nominal ``R`` (``[[noise.variance]]``) a filter is told.
        start: mean start state [x mm, beta rad, gamma rad].
        start_std: standard deviation of the start state per component (0 = deterministic start).
        horizon: episode length in s (insertion speed 1 mm/s, so also the insertion length in mm).
        assumed: names of the fields whose values the paper does not give (our assumption).
    """

    name: str
    description: str
    kappa: float = K_NOMINAL
    curvature: CurvatureModel = field(default_factory=Nominal)
    noise: Ultrasound = field(default_factory=Ultrasound)
    start: tuple[float, float, float] = PAPER_START
    start_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    horizon: float = 100.0
    assumed: tuple[str, ...] = ("horizon",)

    def __post_init__(self):
        def real(v) -> bool:  # a real number, not a bool (True would run at a curvature of 1/mm)
            return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_)) and math.isfinite(v)

        if not (real(self.kappa) and 0 < self.kappa <= 1.0):
            raise ValueError(f"kappa must be a finite curvature in (0, 1] 1/mm (a radius of curvature >= 1 mm), got "
                             f"kappa={self.kappa!r}")
        if not isinstance(self.curvature, CurvatureModel):
            raise TypeError(f"curvature must be a curvature model (init and step of "
                            f"needle_gym.plant.curvature.CurvatureModel), got curvature={self.curvature!r}")
        if not (real(self.horizon) and 0 < self.horizon <= MAX_HORIZON):
            raise ValueError(f"horizon must be a time in (0, {MAX_HORIZON:g}] s, got horizon={self.horizon!r}")
        for name in ("start", "start_std"):
            v = getattr(self, name)
            if not (isinstance(v, (tuple, list)) and len(v) == 3 and all(real(x) for x in v)) \
                    or (name == "start_std" and min(v) < 0):
                what = "3 finite numbers [x, beta, gamma]" + (" >= 0" if name == "start_std" else "")
                raise ValueError(f"{name} must be {what}, got {name}={v!r}")

    def with_(self, **changes) -> Scenario:
        """A copy with some fields changed (e.g. ``get_scenario('nominal').with_(horizon=60.0)``)."""
        return replace(self, **changes)

    def describe(self) -> str:
        """Every value of the scenario, each marked ``paper`` or ``assumed``."""
        lines = [f"{self.name}: {self.description}"]
        for f in fields(self):
            if f.name in ("name", "description", "assumed"):
                continue
            src = "assumed" if f.name in self.assumed else "paper"
            lines.append(f"  {f.name:10s} = {getattr(self, f.name)!r}  [{src}]")
        return "\n".join(lines)


_R_PAPER = 0.02  # mm^2 (the paper's "R = 0.02", read as a variance: MODEL.md O1)
_R_US = 0.16  # mm^2: ultrasound sd 0.4 mm, the typical value in MODEL.md's real-world ranges ("Scenarios")

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in [
        Scenario("nominal", "no curvature deviation, measurement variance exactly 0.02 mm^2"),
        Scenario(
            "paper-table1-2pct",
            "Table 1 / Fig. 2: curvature off by up to +/-2 % (one uniform offset per run)",
            curvature=ConstantOffset(2.0),
            assumed=("horizon", "curvature"),
        ),
        Scenario(
            "paper-table1-5pct",
            "Table 1: curvature off by up to +/-5 % (one uniform offset per run)",
            curvature=ConstantOffset(5.0),
            assumed=("horizon", "curvature"),
        ),
        Scenario(
            "paper-table2-5pct",
            "Table 2 / Fig. 3: measurement variance off by up to +/-5 % (new value every step)",
            noise=Ultrasound(_R_PAPER, variance_deviation=0.05),
            assumed=("horizon", "noise"),
        ),
        Scenario(
            "paper-table2-10pct",
            "Table 2 / Fig. 3: measurement variance off by up to +/-10 % (new value every step)",
            noise=Ultrasound(_R_PAPER, variance_deviation=0.10),
            assumed=("horizon", "noise"),
        ),
        Scenario(
            "paper-table3",
            "Table 3 / Figs. 4-7: curvature +/-5 % and measurement variance +/-5 %",
            curvature=ConstantOffset(5.0),
            noise=Ultrasound(_R_PAPER, variance_deviation=0.05),
            assumed=("horizon", "curvature", "noise"),
        ),
        Scenario("paper-table4", "Table 4 / Fig. 8: no model uncertainty, no noise deviation"),
        Scenario(
            "breathing",
            "ultrasound sd 0.4 mm with a breathing-like +/-80 % variance cycle (4 s), curvature drifting +/-5 %",
            curvature=Drift(5.0, tau=20.0),
            noise=Ultrasound(_R_US, breathing_amplitude=0.8, breathing_period=4.0),
            assumed=("horizon", "curvature", "noise"),
        ),
        Scenario(
            "tissue-layers",
            "three tissue layers: curvature x1.0, then x1.5 from 30 mm, then x0.8 from 65 mm; sd 0.4 mm",
            curvature=TissueLayers((0.0, 30.0, 65.0), (1.0, 1.5, 0.8)),
            noise=Ultrasound(_R_US),
            assumed=("horizon", "curvature", "noise"),
        ),
        Scenario(
            "outliers-dropouts",
            "sd 0.4 mm, 5 % outliers of +/-3 mm, 10 % dropped frames, curvature per-step +/-5 %",
            curvature=PerStep(5.0),
            noise=Ultrasound(_R_US, outlier_prob=0.05, outlier_magnitude=3.0, dropout_prob=0.10),
            assumed=("horizon", "curvature", "noise"),
        ),
        Scenario(
            "wide-start",
            "Table 3's uncertainty, start x0 ~ N(-3 mm, (1.5 mm)^2): from beyond about -5 mm feedback "
            "linearisation demands more curvature than the needle has",
            curvature=ConstantOffset(5.0),
            noise=Ultrasound(_R_PAPER, variance_deviation=0.05),
            start_std=(1.5, 0.0, 0.0),
            assumed=("horizon", "curvature", "noise", "start_std"),
        ),
        Scenario(
            "curvature-unknown",
            "radius of curvature per run log-uniform on 50-300 mm (k'/k = 0.41-2.44), measurement variance +/-5 %",
            curvature=LogUniformRadius(50.0, 300.0),
            noise=Ultrasound(_R_PAPER, variance_deviation=0.05),
            assumed=("horizon", "curvature", "noise"),
        ),
        Scenario(
            "noise-jump",
            "Table 3's uncertainty, then the ultrasound variance x25 (sd x5) from t = 30 s; the filter is told 0.02",
            curvature=ConstantOffset(5.0),
            noise=Ultrasound(_R_PAPER, variance_deviation=0.05, variance_jump_time=30.0, variance_jump_factor=25.0),
            assumed=("horizon", "curvature", "noise"),
        ),
    ]
}


def list_scenarios() -> list[str]:
    """Names of the scenario presets, in a fixed order."""
    return list(SCENARIOS)


#: the curvature models a scenario dict may name (``{"type": "PerStep", "percent": 5.0}``)
CURVATURE_MODELS = {c.__name__: c for c in (Nominal, ConstantOffset, PerStep, Drift, TissueLayers, LogUniformRadius,
                                            Scaled)}
#: the key of a curvature dict that names its model (written by :func:`scenario_to_dict`)
CURVATURE_TAG = "type"
_TUPLE_FIELDS = ("start", "start_std", "assumed")


def _fields_of(cls) -> list[str]:
    return [f.name for f in fields(cls)]


def _jsonable(value):
    return [_jsonable(v) for v in value] if isinstance(value, (tuple, list)) else value


def scenario_to_dict(scenario) -> dict:
    """``scenario`` as plain JSON types (tuples as lists; ``noise`` a dict of its fields; ``curvature`` a dict of
    its fields tagged with its class, ``{"type": "ConstantOffset", "percent": 5.0}``); :func:`scenario_from_arg`
    (and :func:`get_scenario`) take it back. This is what an env's ``spec.kwargs["scenario"]`` holds, so that
    ``EnvSpec.to_json()`` / ``from_json()`` and ``gym.make`` of the result rebuild the env."""
    sc = get_scenario(scenario)
    out = {name: _jsonable(getattr(sc, name)) for name in _fields_of(Scenario)}
    out["curvature"] = {CURVATURE_TAG: type(sc.curvature).__name__,
                        **{k: _jsonable(v) for k, v in asdict(sc.curvature).items()}}
    out["noise"] = {k: _jsonable(v) for k, v in asdict(sc.noise).items()}
    return out


def get_scenario(scenario) -> Scenario:
    """The preset called ``scenario`` (or ``scenario`` itself if it is already a :class:`Scenario`; a dict:
    :func:`scenario_from_arg`, e.g. of what :func:`scenario_to_dict` writes)."""
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, Mapping):
        return scenario_from_arg(scenario)
    if not isinstance(scenario, str) or scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {list_scenarios()}, a Scenario or a dict of Scenario fields "
                         f"(scenario_to_dict), got scenario={scenario!r}")
    return SCENARIOS[scenario]


def _curvature_from_dict(d: Mapping, base: Scenario | None):
    """The curvature model of a dict of its fields: the class named by ``"type"`` (as :func:`scenario_to_dict`
    writes), else (a plain ``dataclasses.asdict``, what ``EnvSpec.to_json`` makes of a Scenario object) the one
    class whose fields are exactly the dict's keys, else (ambiguous, e.g. ``percent`` alone fits ConstantOffset,
    PerStep and Drift) the class of the preset the scenario dict is named after."""
    d = dict(d)
    name = d.pop(CURVATURE_TAG, None)
    if name is not None:
        if name not in CURVATURE_MODELS:
            raise ValueError(f"scenario['curvature']['{CURVATURE_TAG}'] must be one of {list(CURVATURE_MODELS)}, "
                             f"got {name!r}")
        candidates = [CURVATURE_MODELS[name]]
    else:
        candidates = [c for c in CURVATURE_MODELS.values() if set(_fields_of(c)) == set(d)]
        if len(candidates) > 1 and base is not None and type(base.curvature) in candidates:
            candidates = [type(base.curvature)]
    if len(candidates) != 1:
        fits = [c.__name__ for c in candidates] or "none"
        raise ValueError(f"scenario['curvature']={d!r} does not say which curvature model it is (fits: {fits}); add "
                         f"'{CURVATURE_TAG}': one of {list(CURVATURE_MODELS)}, or pass the model object")
    cls = candidates[0]
    unknown = [k for k in d if k not in _fields_of(cls)]
    if unknown:
        raise ValueError(f"scenario['curvature'] has unknown field(s) {unknown} for {cls.__name__}; its fields are "
                         f"{_fields_of(cls)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def scenario_from_arg(value) -> Scenario:
    """The :class:`Scenario` an env's ``scenario=`` argument means: a preset name (``list_scenarios()``), a
    ``Scenario``, or a dict of Scenario fields -- what :func:`scenario_to_dict` writes (the env's
    ``spec.kwargs``), or what ``EnvSpec.to_json()`` / ``from_json()`` make of a Scenario object
    (``dataclasses.asdict``: ``curvature`` and ``noise`` as dicts of their fields, tuples as lists).

    A dict is checked: unknown keys are named; fields it leaves out come from the preset named by its ``name``
    (or the Scenario defaults); ``curvature`` as a dict is resolved by :func:`_curvature_from_dict`, ``noise`` as a
    dict builds an :class:`~needle_gym.plant.ultrasound.Ultrasound`. Anything else is a ``TypeError`` naming what
    is allowed.
    """
    if isinstance(value, Scenario):
        return value
    if isinstance(value, str):
        return get_scenario(value)
    if not isinstance(value, Mapping):
        raise TypeError(f"scenario must be a name from list_scenarios() {list_scenarios()}, a Scenario or a dict of "
                        f"Scenario fields, got scenario={value!r} (a {type(value).__name__})")
    allowed = _fields_of(Scenario)
    unknown = [k for k in value if k not in allowed]
    if unknown:
        raise ValueError(f"scenario dict has unknown keys {unknown}; the fields of a Scenario are {allowed}")
    kw = dict(value)
    base = SCENARIOS.get(kw.get("name")) if isinstance(kw.get("name"), str) else None
    if base is None and not {"name", "description"} <= set(kw):
        raise ValueError(f"scenario dict must have 'name' and 'description' (or a preset's name, "
                         f"{list_scenarios()}), got the fields {list(kw)}")
    if isinstance(kw.get("curvature"), Mapping):
        kw["curvature"] = _curvature_from_dict(kw["curvature"], base)
    if isinstance(kw.get("noise"), Mapping):
        noise = dict(kw["noise"])
        unknown = [k for k in noise if k not in _fields_of(Ultrasound)]
        if unknown:
            raise ValueError(f"scenario['noise'] has unknown field(s) {unknown}; the fields of Ultrasound are "
                             f"{_fields_of(Ultrasound)}")
        try:
            kw["noise"] = Ultrasound(**noise)
        except (TypeError, ValueError) as e:
            raise type(e)(f"scenario['noise'] {noise!r} does not make an Ultrasound: {e}") from None
    for key in _TUPLE_FIELDS:
        if isinstance(kw.get(key), list):
            kw[key] = tuple(kw[key])
    try:
        out = replace(base, **kw) if base is not None else Scenario(**kw)
    except (TypeError, ValueError) as e:  # a field of the wrong type or value (e.g. a str where a number belongs)
        raise type(e)(f"scenario dict {value!r} does not make a Scenario: {e}") from None
    return base if out == base else out
