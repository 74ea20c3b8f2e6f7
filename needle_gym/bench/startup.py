"""Start-up: ``import needle_gym``, then the first step of ``gym.make("NeedleSteering-v0")`` (the ASVD-UKF in the
env), each in a fresh interpreter, so nothing of this process is reused (the operating system's file cache and
Python's bytecode caches are, as for a user's second run).

``run(repeats=5)`` returns rows like :mod:`needle_gym.bench.filters`' with the medians over ``repeats`` fresh
interpreters: the import alone (the package reads its names lazily), and the import plus ``gym.make``, ``reset``
and one ``step`` (which import SciPy, python-control, the filters and the env); the target on the second: 5 s.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

__all__ = ["run"]

_SCRIPT = """
import json, time
t0 = time.perf_counter()
import gymnasium as gym, numpy as np, needle_gym
t1 = time.perf_counter()
env = gym.make("NeedleSteering-v0")
env.reset(seed=0)
env.step(np.zeros(1, np.float32))
print(json.dumps([t1 - t0, time.perf_counter() - t0]))
"""


def _once() -> tuple[float, float]:
    r = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True, check=True)
    imp, total = json.loads(r.stdout.strip().splitlines()[-1])
    return imp, total


def run(repeats: int = 5, quick: bool = False) -> list[dict]:
    times = np.array([_once() for _ in range(max(1, repeats))])
    imp, total = np.median(times, axis=0)
    return [dict(name="import needle_gym, a fresh interpreter", value=float(imp), unit="s", target="-", ok=True),
            dict(name="import + gym.make + reset + first step (estimate mode), a fresh interpreter",
                 value=float(total), unit="s", target="<= 5 s", ok=bool(total <= 5.0))]
