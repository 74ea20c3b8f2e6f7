"""needle-gym: steering flexible bevel-tip needles under uncertainty (Lou, Zhang & Liang 2022).

``import needle_gym`` registers ``NeedleSteering-v0`` (single env and native vector env, which ``make_vec`` picks
by default) and ``NeedleTarget3D-v0`` (the 3-D task, :mod:`needle_gym.target3d`). The registrations set no
``max_episode_steps`` (so no ``TimeLimit`` wrapper): the envs truncate themselves.
"""

from gymnasium.envs.registration import register

#: the public names, each read from its home on first use (PEP 562), so that importing a subpackage such as
#: needle_gym.filters or needle_gym.controllers does not import the envs
_HOMES = {
    "K_NOMINAL": "needle_gym.plant.kinematics", "from_z": "needle_gym.plant.kinematics",
    "step_full": "needle_gym.plant.kinematics", "step_reduced": "needle_gym.plant.kinematics",
    "to_z": "needle_gym.plant.kinematics",
    "NeedleSteeringEnv": "needle_gym.envs.single", "NeedleSteeringVectorEnv": "needle_gym.envs.vector",
    "SCENARIOS": "needle_gym.plant.scenarios", "Scenario": "needle_gym.plant.scenarios",
    "get_scenario": "needle_gym.plant.scenarios", "list_scenarios": "needle_gym.plant.scenarios",
    "scenario_to_dict": "needle_gym.plant.scenarios",
    "recommended": "needle_gym.stack",
}
__all__ = sorted(_HOMES)


def __getattr__(name: str):
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'needle_gym' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_HOMES))


try:  # one home for the version: pyproject.toml, read from the installed distribution's metadata
    from importlib.metadata import PackageNotFoundError, version

    __version__ = version("needle-gym")
except PackageNotFoundError:  # pragma: no cover - run from a folder that was never installed
    __version__ = "unknown"

register(
    id="NeedleSteering-v0",
    entry_point="needle_gym.envs.single:NeedleSteeringEnv",
    vector_entry_point="needle_gym.envs.vector:NeedleSteeringVectorEnv",
)
register(
    id="NeedleTarget3D-v0",
    entry_point="needle_gym.target3d.single:NeedleTarget3DEnv",
    vector_entry_point="needle_gym.target3d.vector:NeedleTarget3DVectorEnv",
)
