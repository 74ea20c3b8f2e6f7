"""The settings on which controllers are compared (the baselines' tables, tuning, RL claims): one home.

Each setting is a scenario plus env keyword arguments; every controller of a setting is fed the same estimate,
the env's ASVD-UKF (:data:`FILTER`), on the same seeds. ``x0 = -5 / -6 mm`` move the ``wide-start`` scenario's
start to a fixed ``x0`` (the paper's angles, no start spread), so the filter's prior mean is the true start.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["FILTER", "Setting", "SETTINGS", "get_setting", "list_settings"]

#: the estimate every controller of a setting is fed (the env's filter)
FILTER = "asvd-ukf"


@dataclass(frozen=True)
class Setting:
    """A comparison setting: ``scenario()`` the :class:`~needle_gym.plant.scenarios.Scenario`, ``env_kwargs`` the rest
    (e.g. ``u_max``) of the env's keyword arguments."""

    name: str
    scenario_name: str
    x0: float | None = None
    env_kwargs: dict = field(default_factory=dict)

    def scenario(self):
        from needle_gym.plant.scenarios import get_scenario

        sc = get_scenario(self.scenario_name)
        if self.x0 is None:
            return sc
        return sc.with_(name=f"{self.scenario_name}, x0 = {self.x0:g} mm", start=(self.x0, *sc.start[1:]),
                        start_std=(0.0, 0.0, 0.0))

    @property
    def u_max(self) -> float:
        from needle_gym.controllers import DEFAULT_U_MAX

        return float(self.env_kwargs.get("u_max", DEFAULT_U_MAX))

    def env(self, obs_mode: str = "estimate") -> dict:
        """Keyword arguments of the vector env for this setting: scenario, ``obs_mode`` (``"estimate"``: the env
        runs :data:`FILTER`; ``"state"``: true-state feedback, no filter) and the rest."""
        kw = dict(scenario=self.scenario(), obs_mode=obs_mode, **self.env_kwargs)
        if obs_mode == "estimate":
            kw["filter"] = FILTER
        return kw


SETTINGS: dict[str, Setting] = {s.name: s for s in (
    Setting("paper-table3", "paper-table3"),
    Setting("wide-start", "wide-start"),
    Setting("x0 = -5 mm", "wide-start", x0=-5.0),
    Setting("x0 = -6 mm", "wide-start", x0=-6.0),
    Setting("u_max = 0.01", "paper-table3", env_kwargs={"u_max": 0.01}),
    Setting("outliers-dropouts", "outliers-dropouts"),
)}


def list_settings() -> list[str]:
    return list(SETTINGS)


def get_setting(name: str) -> Setting:
    if name not in SETTINGS:
        raise ValueError(f"setting must be one of {list(SETTINGS)}, got setting={name!r}")
    return SETTINGS[name]
