"""The 3-D task's scenarios: the target, the obstacles, the curvature and the ultrasound, each value marked.

``get_scenario3d(name)`` returns a frozen :class:`Target3DScenario`; ``describe()`` prints every value with its
source: ``paper`` (Lou, Zhang & Liang 2022: the nominal curvature 1/122 mm^-1, the measurement variance 0.02 mm^2,
the +/-5 % curvature fluctuation) or ``assumed`` (ours; the paper regulates a plane and gives no 3-D task). The
curvature and the ultrasound reuse the 2-D env's models (:mod:`needle_gym.plant.curvature`,
:class:`needle_gym.plant.ultrasound.Ultrasound`, applied to each lateral axis by
:class:`needle_gym.target3d.sensor.TransverseUltrasound`).

Geometry (all assumed): the needle enters at the origin heading along +z (insertion at 1 mm/s); the target is a
sphere of radius ``target_radius`` = 1.5 mm whose centre lies at depth ``U(target_depth)`` and, laterally, uniformly
in a disc of radius ``target_lateral`` times the nominal reach at that depth (``R - sqrt(R^2 - z^2)``, the
lateral offset of a full-curvature arc, ``R = 1/kappa``), at most ``target_lateral_max`` mm. Obstacles are spheres:
the first sits on the chord from the entry to the target at a uniform fraction ``obstacle_depth`` of the target's
depth, its centre off the chord by at most ``obstacle_offset`` of its radius (so the chord, the straight line to the
target, always hits it),
radius ``U(obstacle_radius)``; a second, if ``obstacles == 2``, sits beside the first on a random side, touching it
(a wall the path must go round). What share of episodes the straight insertion (along +z) and the naive
(obstacle-blind) path hit is measured by the study (``needle-gym target3d``), not set here.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, fields, replace

import numpy as np

from needle_gym.plant.curvature import ConstantOffset, CurvatureModel, LogUniformRadius, TissueLayers
from needle_gym.plant.kinematics import K_NOMINAL
from needle_gym.plant.ultrasound import Ultrasound

__all__ = ["Target3DScenario", "SCENARIOS3D", "get_scenario3d", "list_scenarios3d", "MAX_OBSTACLES"]

#: obstacle slots of the observation (a scenario has 0 to this many)
MAX_OBSTACLES = 2


def _real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_)) and math.isfinite(v)


@dataclass(frozen=True)
class Target3DScenario:
    """One setting of the 3-D task (the module docstring gives the geometry).

    Attributes:
        name, description: the preset's id and one line for humans.
        kappa: nominal curvature (1/mm), what controllers and filters are told.
        curvature: the true curvature's model (:mod:`needle_gym.plant.curvature`); duty cycling scales it.
        noise: the ultrasound's settings, applied to each lateral axis (x, y) of the frame.
        target_depth: (min, max) depth of the target's centre, mm.
        target_lateral: the lateral disc's radius as a fraction of the nominal reach at the target's depth.
        target_lateral_max: cap of that radius, mm.
        target_radius: the target sphere's radius, mm.
        obstacles: how many obstacle spheres (0 ... MAX_OBSTACLES).
        obstacle_radius: (min, max) radius of an obstacle, mm.
        obstacle_depth: (min, max) of the first obstacle's depth as a fraction of the target's depth.
        obstacle_offset: the first obstacle's largest distance from the chord, as a fraction of its radius.
        start_std: sd of the start pose ``[x mm, y mm, alpha rad, beta rad, gamma rad]`` around the entry at the
            origin heading +z with ``gamma = 0`` (a filter is told this prior).
        horizon: episode length in s (truncation; the target depth is reached long before).
        assumed: the fields whose values are ours.
    """

    name: str
    description: str
    kappa: float = K_NOMINAL
    curvature: CurvatureModel = field(default_factory=lambda: ConstantOffset(5.0))
    noise: Ultrasound = field(default_factory=lambda: Ultrasound(0.02))
    target_depth: tuple[float, float] = (60.0, 120.0)
    target_lateral: float = 0.4
    target_lateral_max: float = 20.0
    target_radius: float = 1.5
    obstacles: int = 0
    obstacle_radius: tuple[float, float] = (1.0, 2.0)
    obstacle_depth: tuple[float, float] = (0.4, 0.6)
    obstacle_offset: float = 0.5
    start_std: tuple[float, ...] = (0.2, 0.2, math.radians(1.0), math.radians(1.0), math.radians(5.0))
    horizon: float = 400.0
    assumed: tuple[str, ...] = ("target_depth", "target_lateral", "target_lateral_max", "target_radius", "obstacles",
                                "obstacle_radius", "obstacle_depth", "obstacle_offset", "start_std", "horizon")

    def __post_init__(self):
        if not (_real(self.kappa) and 0 < self.kappa <= 1.0):
            raise ValueError(f"kappa must be a finite curvature in (0, 1] 1/mm, got kappa={self.kappa!r}")
        if not isinstance(self.curvature, CurvatureModel):
            raise TypeError(f"curvature must be a curvature model (needle_gym.plant.curvature), got {self.curvature!r}")
        if not isinstance(self.noise, Ultrasound):
            raise TypeError(f"noise must be a needle_gym.plant.ultrasound.Ultrasound, got noise={self.noise!r}")
        for name, lo, hi in (("target_depth", 10.0, 300.0), ("obstacle_radius", 0.1, 20.0),
                             ("obstacle_depth", 0.05, 0.95)):
            v = getattr(self, name)
            if not (isinstance(v, (tuple, list)) and len(v) == 2 and all(_real(x) for x in v)
                    and lo <= v[0] <= v[1] <= hi):
                raise ValueError(f"{name} must be (min, max) with {lo:g} <= min <= max <= {hi:g}, got {name}={v!r}")
        for name, lo, hi in (("target_lateral", 0.0, 1.0), ("target_lateral_max", 0.0, 100.0),
                             ("target_radius", 0.1, 20.0), ("obstacle_offset", 0.0, 0.99),
                             ("horizon", 1.0, 3600.0)):
            v = getattr(self, name)
            if not (_real(v) and lo <= v <= hi):
                raise ValueError(f"{name} must be a number in [{lo:g}, {hi:g}], got {name}={v!r}")
        if isinstance(self.obstacles, (bool, np.bool_)) or not isinstance(self.obstacles, numbers.Integral) \
                or not 0 <= self.obstacles <= MAX_OBSTACLES:
            raise ValueError(f"obstacles must be an integer in 0..{MAX_OBSTACLES}, got obstacles={self.obstacles!r}")
        v = self.start_std
        if not (isinstance(v, (tuple, list)) and len(v) == 5 and all(_real(x) and 0 <= x <= 5.0 for x in v)):
            raise ValueError(f"start_std must be 5 sds [x mm, y mm, alpha, beta, gamma rad] in [0, 5], got {v!r}")
        if max(v[2:4]) > math.radians(10.0):
            raise ValueError(f"start_std's alpha and beta sds must be <= 10 deg (6 sds inside the heading limit), "
                             f"got start_std={v!r}")

    def with_(self, **changes) -> Target3DScenario:
        """A copy with some fields changed."""
        return replace(self, **changes)

    def describe(self) -> str:
        """Every value of the scenario, each marked ``paper`` or ``assumed``."""
        lines = [f"{self.name}: {self.description}"]
        for f in fields(self):
            if f.name not in ("name", "description", "assumed"):
                src = "assumed" if f.name in self.assumed else "paper"
                lines.append(f"  {f.name:18s} = {getattr(self, f.name)!r}  [{src}]")
        return "\n".join(lines)


_BASE = Target3DScenario("open", "no obstacles; curvature +/-5 % per run; the paper's ultrasound variance per axis")
_OBST = _BASE.with_(obstacles=2, target_depth=(90.0, 120.0), target_lateral=0.15)

SCENARIOS3D: dict[str, Target3DScenario] = {
    s.name: s
    for s in [
        _BASE,
        _OBST.with_(name="obstacles", description="two touching spheres (r 1-2 mm, vessels) across the chord at "
                    "40-60 % of the depth; curvature +/-5 %; the paper's ultrasound"),
        _OBST.with_(name="curvature-unknown", description="the obstacles, with the radius of curvature unknown: "
                    "log-uniform 50-300 mm per run", curvature=LogUniformRadius(50.0, 300.0),
                    assumed=_BASE.assumed + ("curvature",)),
        _BASE.with_(name="tissue-layers", description="no obstacles; curvature x1, x0.75, x1.5 from 0, 30, 70 mm "
                    "deep (tissue layers)", curvature=TissueLayers((0.0, 30.0, 70.0), (1.0, 0.75, 1.5)),
                    assumed=_BASE.assumed + ("curvature",)),
        _BASE.with_(name="outliers-dropouts", description="no obstacles; ultrasound sd 0.4 mm, 5 % outliers of "
                    "3 mm, 10 % frames dropped", noise=Ultrasound(0.16, outlier_prob=0.05, outlier_magnitude=3.0,
                                                                dropout_prob=0.10),
                    assumed=_BASE.assumed + ("noise",)),
    ]
}


def list_scenarios3d() -> list[str]:
    """The names of the 3-D scenarios."""
    return list(SCENARIOS3D)


def get_scenario3d(scenario) -> Target3DScenario:
    """The scenario of this name (or the :class:`Target3DScenario` itself)."""
    if isinstance(scenario, Target3DScenario):
        return scenario
    if not isinstance(scenario, str) or scenario not in SCENARIOS3D:
        raise ValueError(f"scenario must be a Target3DScenario or one of {list_scenarios3d()}, got {scenario!r}")
    return SCENARIOS3D[scenario]
