"""Start-up: ``import needle_gym``, then the first step of ``gym.make("NeedleSteering-v0")`` (the ASVD-UKF in the
env, on the filters' compiled kernel), each in a fresh interpreter, so nothing of this process is reused (the
operating system's file cache and Python's bytecode caches are, as for a user's second run).

``run(repeats=5)`` returns rows like :mod:`needle_gym.bench.filters`' with the medians over ``repeats`` fresh
interpreters: the import alone (the package reads its names lazily and imports neither numba nor the kernel), and
the import plus ``gym.make``, ``reset`` and one ``step`` (which import SciPy, python-control, numba, the filters and
the env, and compile or load the kernel) twice: cold, with an empty numba cache (``NUMBA_CACHE_DIR`` a new folder:
the first run after an install), target 5 s; and cached (the same folder again), target 1 s.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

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


def _once(cache_dir: str) -> tuple[float, float]:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    r = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True, check=True, env=env)
    imp, total = json.loads(r.stdout.strip().splitlines()[-1])
    return imp, total


def run(repeats: int = 5, quick: bool = False) -> list[dict]:
    cold, cached = [], []
    for _ in range(max(1, repeats)):
        with tempfile.TemporaryDirectory(prefix="needle-gym-numba-") as d:
            cold.append(_once(d))
            cached.append(_once(d))
    imp = float(np.median([c[0] for c in cold + cached]))
    t_cold = float(np.median([c[1] for c in cold]))
    t_cached = float(np.median([c[1] for c in cached]))
    return [dict(name="import needle_gym, a fresh interpreter", value=imp, unit="s", target="-", ok=True),
            dict(name="import + gym.make + reset + first step (estimate mode), cold: no numba cache",
                 value=t_cold, unit="s", target="<= 5 s", ok=bool(t_cold <= 5.0)),
            dict(name="import + gym.make + reset + first step (estimate mode), numba's cache written",
                 value=t_cached, unit="s", target="<= 1 s", ok=bool(t_cached <= 1.0))]
