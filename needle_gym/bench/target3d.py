"""Speed of the 3-D task: its vector env against the 2-D env's in the same process, and the planner's time per
decision. Called by ``needle-gym bench``."""

from __future__ import annotations

import time

from needle_gym.bench.env import vec_stepper
from needle_gym.bench.timing import median_rates_in_turn, median_run

__all__ = ["run"]

ENVS = 4096


def _planner_ms(rows: int, steps: int, repeats: int) -> float:
    """Median wall time (ms) per row-decision of the arc planner + aim-and-spin law over the first ``steps`` periods
    of ``rows`` 'obstacles' episodes (replanning every 10 periods and at each via point, as in the study)."""
    from needle_gym.controllers.aim_and_spin import AimAndSpin, ArcPlanner
    from needle_gym.target3d.vector import NeedleTarget3DVectorEnv

    def once(warm: bool) -> float:
        env = NeedleTarget3DVectorEnv(rows, scenario="obstacles", obs_mode="state")
        _, info = env.reset(seed=0)
        law, planner, k = AimAndSpin(), ArcPlanner(), env.config.scenario.kappa
        spent = 0.0
        for _ in range(steps // 10 if warm else steps):
            t0 = time.perf_counter()
            a = law(info["state"], planner(info["state"], info["target"], info["obstacles"], k), k)
            spent += time.perf_counter() - t0
            info = env.step(a)[-1]
        return 1e3 * spent / ((steps // 10 if warm else steps) * rows)

    return median_run(once, repeats)


def run(repeats: int = 5, quick: bool = False) -> list[dict]:
    """The 3-D task's speed figures, each with its target (``ok``: met)."""
    import needle_gym  # noqa: F401  (registers the envs)

    steps = 10 if quick else 40
    native = "vector_entry_point"
    rates = median_rates_in_turn({"2d": vec_stepper(ENVS, native, obs_mode="state"),
                                  "3d": vec_stepper(ENVS, native, "NeedleTarget3D-v0", (0.1, 0.5), obs_mode="state")},
                                 steps, repeats)
    r2, r3 = rates["2d"] * ENVS, rates["3d"] * ENVS
    rows = [dict(name=f"2-D native vector env, {ENVS} envs, obs_mode=state, reference", value=r2,
                 unit="env-steps/s", target="-", ok=True),
            dict(name=f"3-D vector env (NeedleTarget3D-v0), {ENVS} envs, obs_mode=state", value=r3,
                 unit="env-steps/s", target=">= 0.3 x the 2-D env", ratio=r3 / r2, ok=r3 >= 0.3 * r2)]
    for n, k in ((1, 100 if quick else 400), (1000, 30 if quick else 100)):
        ms = _planner_ms(n, k, repeats)
        rows.append(dict(name=f"arc planner + aim-and-spin, {n} row(s), 'obstacles' (first {k} periods)", value=ms,
                         unit="ms per row-decision", target="-", ok=True))
    return rows
