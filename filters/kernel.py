"""The hook for the compiled kernel of :class:`needle_gym.filters.SigmaPointFilter` (``compiled=``): a model an
application supplies as numba-jitted code.

The generic filter calls ``fx``/``hx`` on NumPy arrays of sigma points; for a small filter NumPy's cost per call
outweighs the arithmetic, and even for a large batch the steps between the model calls cost tens of NumPy calls.
The compiled kernel (:mod:`needle_gym.filters.compiled`: one step, every row, written for numba) takes the whole
step in one call. It needs the model as jitted functions (of one row's sigma points), and the application compiles
the rows' loop with them (numba caches a function only when the functions it calls are globals of its module, so the two
drivers live beside the model). A :class:`CompiledModel` holds them:

``steps(mode, inp, Q, uy, prm, theta, out, lo, hi) -> n_failed``
    a ``numba.njit(cache=True)`` function that fills rows ``lo..hi-1`` of ``out`` (the filter's new array, shaped
    as ``inp``: allocated by the caller, as returning an array numba allocated costs more than the step of one
    small filter) with the rows' step: the algebra of :mod:`needle_gym.filters.compiled` around the application's
    jitted ``fx``/``hx`` (module globals), and returns the number of rows it could not take. The filter calls it
    with ``lo, hi = 0, B``; the row range lets ``steps_parallel`` call it per chunk, so no wrapper of it is
    compiled (each level of jitted calls re-optimises the code it inlines: a wrapper cost 1.5 s of a cold start);
``steps_parallel``
    the same with ``parallel=True``, the rows split in chunks over ``numba.prange`` (used from
    :data:`PARALLEL_MIN_ROWS` rows on);
``theta``
    the model's parameters, a float64 array that the drivers hand to the model's jitted functions (the needle
    model's: ``fx_points(Z, U, theta, O, lo, hi)`` and ``hx(x, theta)``);
``fx_batch`` (optional)
    ``fx_batch(X, u) -> X_next``: the filter's ``fx`` (same arguments, same result) in compiled code, for a batch of
    points. The generic code calls it instead of ``fx`` where the kernel does not apply (a batch over
    :data:`COMPILED_MAX_ROWS` rows, an option outside the kernel): there the rows' algebra is NumPy's, vectorised
    over the batch, and the model, the largest cost, is compiled.

Decorate both with :func:`keyed_cache` (outermost). The application must make ``fx``/``hx`` compute what the
filter's NumPy ``fx``/``hx`` compute (the generic code runs them where the kernel does not apply) and test the two
equal. Where the kernel applies and what falls back to the generic code: :mod:`needle_gym.filters.compiled_steps`.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["CompiledModel", "PARALLEL_MIN_ROWS", "COMPILED_MAX_ROWS", "allow_rows", "keyed_cache"]

#: From this many rows on the filter calls ``steps_parallel`` (numba's threads); below it ``steps``.
PARALLEL_MIN_ROWS = 256
#: The largest batch the kernel takes by default: the largest where it is faster than the generic code for every
#: preset (measured on the needle model, one thread, us per row, kernel / generic code with the model's
#: ``fx_batch``: UKF 1.72 / 2.08 at 64 rows, 1.68 / 1.25 at 128, 1.43 / 0.61 at 512; robust-ukf 2.29 / 5.07 at 64,
#: 2.05 / 1.54 at 512). Larger batches run the generic code, vectorised over the rows. Raise it to run large batches
#: on the kernel (the bench does, to state both).
COMPILED_MAX_ROWS = 64


@contextlib.contextmanager
def allow_rows(rows: int):
    """Within the block the kernel takes batches of up to ``rows`` rows (:data:`COMPILED_MAX_ROWS` raised to it,
    never lowered), then the cap is put back: to compile or time the kernel on a large batch."""
    global COMPILED_MAX_ROWS
    before = COMPILED_MAX_ROWS
    COMPILED_MAX_ROWS = max(before, int(rows))
    try:
        yield
    finally:
        COMPILED_MAX_ROWS = before


@dataclass(frozen=True, eq=False)
class CompiledModel:
    """The application's compiled model (module docstring); ``rebuild``: ``(callable, args)`` that makes it again
    (how it pickles; numba's dispatchers are module globals, rebuilt by import)."""

    steps: Callable
    steps_parallel: Callable
    theta: np.ndarray
    rebuild: tuple | None = field(default=None, repr=False)
    fx_batch: Callable | None = field(default=None, repr=False)

    def __reduce__(self):
        if self.rebuild is None:
            raise TypeError("a CompiledModel without rebuild=(callable, args) cannot be pickled")
        return self.rebuild


def keyed_cache(dispatcher):
    """``dispatcher`` (an application's driver, ``njit(cache=True)``) with its disk cache keyed by the source of
    :mod:`needle_gym.filters.compiled` as well as its own: numba checks only the driver's file, so a change to the
    algebra would otherwise load stale code."""
    from numba.core import caching

    here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "compiled.py")

    def stamped(base):
        class Locator(base):
            def get_source_stamp(self):
                st = os.stat(here)
                return super().get_source_stamp(), caching._hash_source_file(here, st.st_mtime, st.st_size)

        return Locator

    class Impl(caching.CompileResultCacheImpl):
        _locator_classes = [stamped(c) for c in caching.CompileResultCacheImpl._locator_classes]

    class Cache(caching.FunctionCache):
        _impl_class = Impl

    dispatcher._cache = Cache(dispatcher.py_func)
    return dispatcher
