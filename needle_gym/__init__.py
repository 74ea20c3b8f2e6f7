"""needle-gym: steering flexible bevel-tip needles under uncertainty (Lou, Zhang & Liang 2022).

``import needle_gym`` registers ``NeedleSteering-v0`` (single env and native vector env, which ``make_vec`` picks
by default). The registration sets no ``max_episode_steps`` (so no ``TimeLimit`` wrapper): the env truncates at
``max_time / dt`` steps itself and reports that length as ``env.spec.max_episode_steps``.
"""

from gymnasium.envs.registration import register

from .dynamics import K_NOMINAL, from_z, step_full, step_reduced, to_z
from .env import NeedleSteeringEnv
from .scenarios import SCENARIOS, Scenario, get_scenario, list_scenarios, scenario_to_dict
from .stack import recommended
from .vector_env import NeedleSteeringVectorEnv

__all__ = [
    "K_NOMINAL",
    "NeedleSteeringEnv",
    "NeedleSteeringVectorEnv",
    "SCENARIOS",
    "Scenario",
    "from_z",
    "get_scenario",
    "list_scenarios",
    "recommended",
    "scenario_to_dict",
    "step_full",
    "step_reduced",
    "to_z",
]
try:  # one home for the version: pyproject.toml, read from the installed distribution's metadata
    from importlib.metadata import PackageNotFoundError, version

    __version__ = version("needle-gym")
except PackageNotFoundError:  # pragma: no cover - run from a folder that was never installed
    __version__ = "unknown"

register(
    id="NeedleSteering-v0",
    entry_point="needle_gym.env:NeedleSteeringEnv",
    vector_entry_point="needle_gym.vector_env:NeedleSteeringVectorEnv",
)
