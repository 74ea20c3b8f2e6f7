"""Random draws for the plant: one generator per env, used in a fixed order.

Each env owns a :class:`numpy.random.Generator`. At every episode start it draws ``RESET_NORMALS`` normals and
``RESET_UNIFORMS`` uniforms, then a block of ``BLOCK`` steps of ``STEP_NORMALS`` normals and ``STEP_UNIFORMS``
uniforms; a new block follows when one is used up. Because the order depends on nothing but the env's own
generator, a vector env of N envs seeded ``seed, seed + 1, ...`` makes exactly the draws of N single envs so
seeded, at the cost of one generator call per env every ``BLOCK`` steps.

Layout (index: meaning):

* reset normals: 0-2 start-state perturbation (x, beta, gamma), 3 curvature-drift initial value;
* reset uniforms: 0 curvature offset, 1 breathing phase;
* step normals: 0 measurement noise, 1 curvature drift;
* step uniforms: 0 variance deviation, 1 outlier, 2 outlier sign, 3 dropout, 4 per-step curvature.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BLOCK", "RESET_NORMALS", "RESET_UNIFORMS", "STEP_NORMALS", "STEP_UNIFORMS", "ScalarDraws",
           "BatchDraws"]

BLOCK = 256
RESET_NORMALS = 4
RESET_UNIFORMS = 2
STEP_NORMALS = 2
STEP_UNIFORMS = 5


class ScalarDraws:
    """Draws of one env as Python floats (the fast path of a single env)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self._pos = BLOCK
        self._n: list = []
        self._u: list = []

    def _refill(self) -> None:
        self._n = self.rng.standard_normal((BLOCK, STEP_NORMALS)).tolist()
        self._u = self.rng.random((BLOCK, STEP_UNIFORMS)).tolist()
        self._pos = 0

    def episode(self) -> tuple[list, list]:
        """Reset draws ``(normals, uniforms)``; starts a fresh block."""
        rn = self.rng.standard_normal(RESET_NORMALS).tolist()
        ru = self.rng.random(RESET_UNIFORMS).tolist()
        self._refill()
        return rn, ru

    def step(self) -> tuple[list, list]:
        """Step draws ``(normals, uniforms)`` as lists of floats."""
        if self._pos == BLOCK:
            self._refill()
        p = self._pos
        self._pos = p + 1
        return self._n[p], self._u[p]


class BatchDraws:
    """Draws of N envs as arrays; env i uses ``rngs[i]`` exactly as :class:`ScalarDraws` would.

    The blocks are stored component-major, ``(STEP_NORMALS, N * BLOCK)``, so that one ``take`` gathers the
    current row of every env.
    """

    def __init__(self, rngs: list[np.random.Generator]):
        self.rngs = list(rngs)
        n = len(self.rngs)
        self._n = np.zeros((STEP_NORMALS, n * BLOCK))
        self._u = np.zeros((STEP_UNIFORMS, n * BLOCK))
        self._pos = np.full(n, BLOCK, dtype=np.intp)
        self._base = np.arange(n, dtype=np.intp) * BLOCK

    def _refill(self, i: int) -> None:
        sl = slice(i * BLOCK, (i + 1) * BLOCK)
        self._n[:, sl] = self.rngs[i].standard_normal((BLOCK, STEP_NORMALS)).T
        self._u[:, sl] = self.rngs[i].random((BLOCK, STEP_UNIFORMS)).T
        self._pos[i] = 0

    def episode(self, idx) -> tuple[np.ndarray, np.ndarray]:
        """Reset draws for envs ``idx``: arrays ``(RESET_NORMALS, len(idx))`` and ``(RESET_UNIFORMS, len(idx))``."""
        idx = np.atleast_1d(idx)
        rn = np.empty((RESET_NORMALS, idx.size))
        ru = np.empty((RESET_UNIFORMS, idx.size))
        for j, i in enumerate(idx.tolist()):
            rn[:, j] = self.rngs[i].standard_normal(RESET_NORMALS)
            ru[:, j] = self.rngs[i].random(RESET_UNIFORMS)
            self._refill(i)
        return rn, ru

    def step(self, idx=None) -> tuple[np.ndarray, np.ndarray]:
        """Step draws for all envs (or envs ``idx``): arrays ``(STEP_NORMALS, n)`` and ``(STEP_UNIFORMS, n)``."""
        if idx is None:
            pos = self._pos
            if pos.max() == BLOCK:
                for i in np.flatnonzero(pos == BLOCK).tolist():
                    self._refill(i)
            flat = self._base + pos
            pos += 1
        else:
            idx = np.atleast_1d(idx)
            for i in idx[self._pos[idx] == BLOCK].tolist():
                self._refill(i)
            flat = self._base[idx] + self._pos[idx]
            self._pos[idx] += 1
        return self._n.take(flat, axis=1), self._u.take(flat, axis=1)

    def unstep(self, idx) -> None:
        """Give back the step draws just taken by envs ``idx`` (they were reset instead of stepped)."""
        self._pos[idx] -= 1
