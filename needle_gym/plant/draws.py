"""Random draws for the plant: one generator per env, used in a fixed order.

Each env owns a :class:`numpy.random.Generator`. At every episode start it draws ``RESET_NORMALS`` normals and
``RESET_UNIFORMS`` uniforms, then a block of ``BLOCK`` steps of ``STEP_NORMALS`` normals and ``STEP_UNIFORMS``
uniforms; a new block follows when one is used up. Because the order depends on nothing but the env's own
generator, a vector env of N envs seeded ``seed, seed + 1, ...`` makes exactly the draws of N single envs so
seeded, at the cost of one generator call per env every ``BLOCK`` steps.

Layout (the order of the generator's columns; the sensor's names come from
:class:`~needle_gym.plant.ultrasound.Ultrasound`, so a new measurement model changes only its own file):

* reset normals: ``start_x, start_beta, start_gamma`` (start-state perturbation), ``drift`` (curvature-drift
  initial value), then the sensor's (none);
* reset uniforms: ``offset`` (curvature offset), then the sensor's (``phase``: breathing phase);
* step normals: the sensor's (``noise``: measurement noise), then ``drift`` (curvature drift);
* step uniforms: the sensor's (``deviation, outlier, outlier_sign, dropout``), then ``curvature``
  (per-step curvature).

The plant gets them as named fields: :data:`ResetDraws` and :data:`StepDraws` (floats for one env, arrays
``(n,)`` for a batch).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from needle_gym.plant.ultrasound import Ultrasound

__all__ = ["BLOCK", "RESET_NORMALS", "RESET_UNIFORMS", "STEP_NORMALS", "STEP_UNIFORMS", "ResetDraws", "StepDraws",
           "DrawLayout", "LAYOUT", "ScalarDraws", "ColumnDraws", "BatchDraws", "RowDraws"]

BLOCK = 256
_RESET_NORMAL_NAMES = ("start_x", "start_beta", "start_gamma", "drift", *Ultrasound.RESET_NORMALS)
_RESET_UNIFORM_NAMES = ("offset", *Ultrasound.RESET_UNIFORMS)
_STEP_NORMAL_NAMES = (*Ultrasound.STEP_NORMALS, "drift")
_STEP_UNIFORM_NAMES = (*Ultrasound.STEP_UNIFORMS, "curvature")
RESET_NORMALS = len(_RESET_NORMAL_NAMES)
RESET_UNIFORMS = len(_RESET_UNIFORM_NAMES)
STEP_NORMALS = len(_STEP_NORMAL_NAMES)
STEP_UNIFORMS = len(_STEP_UNIFORM_NAMES)
#: The draws of an episode start, by name (the normals, then the uniforms).
ResetDraws = namedtuple("ResetDraws", _RESET_NORMAL_NAMES + _RESET_UNIFORM_NAMES)
#: The draws of one control period, by name (the normals, then the uniforms).
StepDraws = namedtuple("StepDraws", _STEP_NORMAL_NAMES + _STEP_UNIFORM_NAMES)
_new_tuple = tuple.__new__


class DrawLayout(namedtuple("DrawLayout", "Reset Step reset_normals reset_uniforms step_normals step_uniforms")):
    """Which draws an env takes, by name: ``Reset`` / ``Step`` the named tuples of the reset and step draws (their
    fields the normals, then the uniforms) and the four counts. :data:`LAYOUT` is the 2-D env's; another task (the
    3-D env of :mod:`needle_gym.target3d`) names its own with :meth:`of` and draws them with :class:`BatchDraws`."""

    @classmethod
    def of(cls, Reset, Step, reset_normals: int, step_normals: int) -> DrawLayout:
        """The layout of the named tuples ``Reset`` and ``Step`` (module-level, so that an env pickles), whose first
        ``reset_normals`` / ``step_normals`` fields are the normals and the rest the uniforms."""
        return cls(Reset, Step, reset_normals, len(Reset._fields) - reset_normals, step_normals,
                   len(Step._fields) - step_normals)


#: The 2-D env's layout (the module docstring).
LAYOUT = DrawLayout(ResetDraws, StepDraws, RESET_NORMALS, RESET_UNIFORMS, STEP_NORMALS, STEP_UNIFORMS)
_NO_ENVS = np.zeros(0, dtype=np.intp)


class ScalarDraws:
    """Draws of one env as Python floats (the fast path of a single env)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self._pos = BLOCK
        self._rows: list = []

    def _refill(self) -> None:
        n = self.rng.standard_normal((BLOCK, STEP_NORMALS))
        u = self.rng.random((BLOCK, STEP_UNIFORMS))
        self._rows = np.concatenate((n, u), axis=1).tolist()  # row p: the fields of StepDraws at step p
        self._pos = 0

    def episode(self) -> ResetDraws:
        """The reset draws (floats); starts a fresh block."""
        rn = self.rng.standard_normal(RESET_NORMALS).tolist()
        ru = self.rng.random(RESET_UNIFORMS).tolist()
        self._refill()
        return ResetDraws(*rn, *ru)

    def step(self) -> StepDraws:
        """The draws of the next step (floats)."""
        if self._pos == BLOCK:
            self._refill()
        p = self._pos
        self._pos = p + 1
        return _new_tuple(StepDraws, self._rows[p])  # StepDraws._make without its Python-level checks


class ColumnDraws:
    """The step of draws held as one array ``_d`` of columns, env i's from column ``_base[i]``, and ``_pos[i]``,
    the row of env i's block its next step reads. A subclass says which envs must refill before a step reads
    (:meth:`_due`), at which column of its own a row lies (:meth:`_row`) and how env i refills (``_refill(i)``):
    :class:`BatchDraws` holds whole blocks, :class:`~needle_gym.plant.lean_draws.LeanBatchDraws` a chunk of one."""

    _Step = StepDraws  # the named tuple of one step's draws (BatchDraws: its layout's)

    def _due(self, pos: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _row(self, pos: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _refill(self, i: int) -> None:
        raise NotImplementedError

    def step(self, idx=None, *, skip=None) -> StepDraws:
        """Step draws for all envs (or envs ``idx``): each field an array ``(n,)``.

        ``skip``: envs (indices) that take no draws this step (they start a new episode instead, next-step
        autoreset): their block is neither advanced nor refilled, so the reset that follows draws from their
        generator exactly where a single env's reset would; their fields hold a stale value to be discarded.
        """
        pos = self._pos
        if idx is None:
            held = None
            if skip is not None and len(skip):
                held = pos[skip]
                pos[skip] = 0  # row 0, never due: read a stale draw, never refill
            for i in self._due(pos).tolist():
                self._refill(i)
            flat = self._base + self._row(pos)
            pos += 1
            if held is not None:
                pos[skip] = held
        else:
            idx = np.atleast_1d(idx)
            for i in idx[self._due(pos[idx])].tolist():
                self._refill(i)
            flat = self._base[idx] + self._row(pos[idx])
            pos[idx] += 1
        return self._Step(*self._d.take(flat, axis=1))


class BatchDraws(ColumnDraws):
    """Draws of N envs as arrays; env i uses ``rngs[i]`` exactly as :class:`ScalarDraws` would.

    The blocks of all envs are stored in one array ``(STEP_NORMALS + STEP_UNIFORMS, N * (BLOCK + 1))``, the
    block of env i from column ``i * (BLOCK + 1)``, so that one ``take`` gathers the current row of every env.
    The one spare column per env keeps the gathered columns off a 2 kB stride (``BLOCK`` float64), which would
    put them all in the same few cache sets: three times slower when the envs keep step.
    """

    def __init__(self, rngs: list[np.random.Generator], layout: DrawLayout = LAYOUT):
        self.rngs = list(rngs)
        self.layout = layout
        self._Step = layout.Step
        n = len(self.rngs)
        self._d = np.zeros((layout.step_normals + layout.step_uniforms, n * (BLOCK + 1)))
        self._pos = np.full(n, BLOCK, dtype=np.intp)
        self._base = np.arange(n, dtype=np.intp) * (BLOCK + 1)

    def _due(self, pos: np.ndarray) -> np.ndarray:
        """The envs (indices into ``pos``) whose block is used up."""
        return np.flatnonzero(pos == BLOCK) if pos.size and pos.max() == BLOCK else _NO_ENVS

    def _row(self, pos: np.ndarray) -> np.ndarray:
        return pos

    def _refill(self, i: int) -> None:
        cols = slice(int(self._base[i]), int(self._base[i]) + BLOCK)
        lay = self.layout
        self._d[:lay.step_normals, cols] = self.rngs[i].standard_normal((BLOCK, lay.step_normals)).T
        self._d[lay.step_normals:, cols] = self.rngs[i].random((BLOCK, lay.step_uniforms)).T
        self._pos[i] = 0

    def reseed(self, i: int, rng: np.random.Generator) -> None:
        """Env ``i`` draws from ``rng`` from its next episode on."""
        self.rngs[i] = rng

    def rng(self, i: int) -> np.random.Generator:
        """Env ``i``'s generator."""
        return self.rngs[i]

    def episode(self, idx) -> ResetDraws:
        """Reset draws for envs ``idx``: each field an array ``(len(idx),)``."""
        idx = np.atleast_1d(idx)
        lay = self.layout
        rn = np.empty((lay.reset_normals, idx.size))
        ru = np.empty((lay.reset_uniforms, idx.size))
        for j, i in enumerate(idx.tolist()):
            rn[:, j] = self.rngs[i].standard_normal(lay.reset_normals)
            ru[:, j] = self.rngs[i].random(lay.reset_uniforms)
            self._refill(i)
        return lay.Reset(*rn, *ru)

class RowDraws:
    """Draws of N envs as one :class:`ScalarDraws` each: lists of float :data:`StepDraws` / :data:`ResetDraws`,
    the same numbers as :class:`BatchDraws` (the same generator calls in the same order); the interface of
    :class:`BatchDraws` for a small batch stepped env by env on floats."""

    _STALE = StepDraws(*[0.5] * (STEP_NORMALS + STEP_UNIFORMS))  # for envs that skip a step (to be discarded)

    def __init__(self, rngs: list[np.random.Generator]):
        self.rngs = list(rngs)
        self._rows = [ScalarDraws(r) for r in self.rngs]

    def reseed(self, i: int, rng: np.random.Generator) -> None:
        self.rngs[i] = rng
        self._rows[i] = ScalarDraws(rng)

    def rng(self, i: int) -> np.random.Generator:
        """Env ``i``'s generator."""
        return self.rngs[i]

    def episode(self, idx) -> list:
        """Reset draws for envs ``idx``: one :data:`ResetDraws` of floats each."""
        return [self._rows[i].episode() for i in np.atleast_1d(idx).tolist()]

    def step(self, idx=None, *, skip=None) -> list:
        """Step draws for all envs (or envs ``idx``): one :data:`StepDraws` of floats each; envs ``skip`` take
        none (see :meth:`BatchDraws.step`) and get a stale value."""
        if idx is not None:
            return [self._rows[i].step() for i in np.atleast_1d(idx).tolist()]
        if skip is None or not len(skip):
            return [r.step() for r in self._rows]
        skip = set(np.asarray(skip).tolist())
        return [self._STALE if i in skip else r.step() for i, r in enumerate(self._rows)]
