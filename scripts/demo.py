"""`make demo`: the package's main job. Until the studies exist: a short rollout of the env, summarised."""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import needle_gym  # noqa: E402


def main() -> int:
    print("Scenarios:", ", ".join(needle_gym.list_scenarios()))
    env = gym.make("NeedleSteering-v0", scenario="paper-table3", obs_mode="measurement")
    obs, info = env.reset(seed=0)
    total, steps = 0.0, 0
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(np.zeros(1, np.float32))
        total, steps, done = total + r, steps + 1, term or trunc
    x, b, g = info["state"]
    print(f"open-loop rollout (u = 0) on paper-table3, seed 0: {steps} steps, t = {info['t']:.2f} s, "
          f"terminated={term}, return={total:.1f}, final x = {x:.3f} mm, beta = {np.degrees(b):.2f} deg, "
          f"gamma = {np.degrees(g):.2f} deg, true curvature = 1/{1 / info['curvature']:.1f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
