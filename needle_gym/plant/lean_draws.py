"""The draws of :class:`~needle_gym.plant.draws.BatchDraws` in a tenth of its memory, for very large vector envs.

:class:`~needle_gym.plant.draws.BatchDraws` holds every env's whole block of ``BLOCK`` steps (about 14 KB per env) and
one :class:`numpy.random.Generator` per env (about 0.9 KB): 16 GB at 10^6 envs. :class:`LeanBatchDraws` makes
the same numbers, bit for bit, from the same generator calls in the same order, holding only the current
``CHUNK`` steps of each env's block (1 KB) and three PCG64 states per env instead of a generator.

Why this works. A block is ``rng.standard_normal((BLOCK, STEP_NORMALS))`` then ``rng.random((BLOCK,
STEP_UNIFORMS))``, and NumPy fills both row by row from the bit stream: drawing the rows ``CHUNK`` at a time gives
the same numbers. The normals (NumPy's ziggurat) take a variable number of 64-bit words, so the ``CHUNK`` rows
of normals that come next are drawn from the PCG64 state saved where the last ones ended (``_ncur``); each uniform
(``random``) takes exactly one word, so the block's uniforms start where its normals end and chunk ``c`` of them
starts ``c * CHUNK * STEP_UNIFORMS`` words later (``_ucur``); the state after the block (``_end``), where the next
episode's reset draws begin, is the uniforms' start advanced by the block's uniforms (``PCG64.advance``). At a
block's start its normals are drawn once in full, to find where its uniforms start; the rows past the first
chunk are thrown away and drawn again when their chunk comes.

The price is Python work per env at every chunk (setting and reading a PCG64 state through NumPy's documented
``bit_generator.state``): measured by ``scripts/soak.py`` (docs/benchmarks.md). The states are the env
generators' own (``seeding.np_random(seed)``, PCG64), so reseeding needs no new layout.
"""

from __future__ import annotations

import numpy as np

from needle_gym.plant.draws import (
    BLOCK,
    RESET_NORMALS,
    RESET_UNIFORMS,
    STEP_NORMALS,
    STEP_UNIFORMS,
    ColumnDraws,
    ResetDraws,
)

__all__ = ["CHUNK", "LeanBatchDraws"]

#: Steps of each env's block held at a time (a divisor of ``BLOCK``). 16, not 32: with 32 a vector env of 10^6
#: envs in estimate mode peaks at 4.3 GB (its filter step takes about 1 KB per env of temporaries); each halving
#: of the chunk saves 0.9 KB per env and doubles the refills (``scripts/soak.py --lean-draws on``).
CHUNK = 16
_FIELDS = STEP_NORMALS + STEP_UNIFORMS
assert BLOCK % CHUNK == 0


def _pcg64_state(state: int, inc: int) -> dict:
    """The ``bit_generator.state`` of a PCG64 at LCG state ``state`` with increment ``inc``."""
    return {"bit_generator": "PCG64", "state": {"state": state, "inc": inc}, "has_uint32": 0, "uinteger": 0}


class LeanBatchDraws(ColumnDraws):
    """The numbers of :class:`~needle_gym.plant.draws.BatchDraws` (same interface, the same ``step``) from a chunk of
    ``CHUNK`` steps per env; ``rngs``: one PCG64 generator per env, whose states are copied (the generators are not
    kept)."""

    def __init__(self, rngs: list[np.random.Generator]):
        n = len(rngs)
        self._bg = np.random.PCG64(0)  # one bit generator for all envs, loaded with an env's state as needed
        self._g = np.random.Generator(self._bg)
        self._inc = [0] * n  # PCG64 increment of env i's generator
        self._end = [0] * n  # PCG64 state where env i's generator stands after its current block
        self._ncur = [0] * n  # state after the normals of env i's current chunk
        self._ucur = [0] * n  # state after the uniforms of env i's current chunk
        for i, r in enumerate(rngs):
            self.reseed(i, r)
        self._d = np.zeros((_FIELDS, n * (CHUNK + 1)))  # env i's chunk from column i * (CHUNK + 1)
        self._pos = np.full(n, BLOCK, dtype=np.intp)  # the next step's row in env i's block
        self._base = np.arange(n, dtype=np.intp) * (CHUNK + 1)

    # -- PCG64 states ------------------------------------------------------------------------------------------
    def _load(self, state: int, inc: int) -> None:
        self._bg.state = _pcg64_state(state, inc)

    def _state(self) -> int:
        return self._bg.state["state"]["state"]

    def reseed(self, i: int, rng: np.random.Generator) -> None:
        """Env ``i`` draws from ``rng``'s state from its next episode on (:meth:`episode` must follow, as in the
        env: the current chunk's generator is gone)."""
        st = rng.bit_generator.state
        if st["bit_generator"] != "PCG64" or st.get("has_uint32"):
            raise ValueError(f"rng must be a PCG64 generator with no buffered 32-bit draw (as seeding.np_random "
                             f"makes), got a {st['bit_generator']} generator with has_uint32="
                             f"{st.get('has_uint32')!r}")
        self._inc[i], self._end[i] = st["state"]["inc"], st["state"]["state"]

    def rng(self, i: int) -> np.random.Generator:
        """A new generator in env ``i``'s state where its next episode's reset draws start (a copy)."""
        bg = np.random.PCG64(0)
        bg.state = _pcg64_state(self._end[i], self._inc[i])
        return np.random.Generator(bg)

    # -- blocks and chunks -------------------------------------------------------------------------------------
    def _put(self, i: int, normals: np.ndarray, uniforms: np.ndarray) -> None:
        b = int(self._base[i])
        self._d[:STEP_NORMALS, b:b + CHUNK] = normals.T
        self._d[STEP_NORMALS:, b:b + CHUNK] = uniforms.T

    def _start_block(self, i: int) -> None:
        """A new block for env ``i`` from the loaded state: its first chunk."""
        g, bg = self._g, self._bg
        normals = g.standard_normal((CHUNK, STEP_NORMALS))
        self._ncur[i] = self._state()
        g.standard_normal((BLOCK - CHUNK) * STEP_NORMALS)  # the rest of the normals: only where they end counts
        uniforms = g.random((CHUNK, STEP_UNIFORMS))
        self._ucur[i] = self._state()
        bg.advance((BLOCK - CHUNK) * STEP_UNIFORMS)
        self._end[i] = self._state()
        self._put(i, normals, uniforms)
        self._pos[i] = 0

    def _due(self, pos: np.ndarray) -> np.ndarray:
        """The envs (indices into ``pos``) about to read the first row of a chunk not yet drawn."""
        return np.flatnonzero((pos % CHUNK == 0) & (pos > 0))

    def _row(self, pos: np.ndarray) -> np.ndarray:
        return pos % CHUNK

    def _refill(self, i: int) -> None:
        """Env ``i``'s chunk that starts at its row ``_pos[i]`` (a multiple of ``CHUNK``), or a new block."""
        if self._pos[i] == BLOCK:
            self._load(self._end[i], self._inc[i])
            self._start_block(i)
            return
        g, inc = self._g, self._inc[i]
        self._load(self._ncur[i], inc)
        normals = g.standard_normal((CHUNK, STEP_NORMALS))
        self._ncur[i] = self._state()
        self._load(self._ucur[i], inc)
        uniforms = g.random((CHUNK, STEP_UNIFORMS))
        self._ucur[i] = self._state()
        self._put(i, normals, uniforms)

    # -- the interface of BatchDraws ---------------------------------------------------------------------------
    def episode(self, idx) -> ResetDraws:
        """Reset draws for envs ``idx``: each field an array ``(len(idx),)``."""
        idx = np.atleast_1d(idx)
        rn = np.empty((RESET_NORMALS, idx.size))
        ru = np.empty((RESET_UNIFORMS, idx.size))
        g = self._g
        for j, i in enumerate(idx.tolist()):
            self._load(self._end[i], self._inc[i])
            rn[:, j] = g.standard_normal(RESET_NORMALS)
            ru[:, j] = g.random(RESET_UNIFORMS)
            self._start_block(i)
        return ResetDraws(*rn, *ru)
