"""Exceptions raised by the filters.

A filter that cannot go on (a covariance that is not positive definite where a Cholesky factor is needed, or a
model that returned non-finite values) raises a subclass of :class:`numpy.linalg.LinAlgError`, so code that
already catches NumPy's linear-algebra failures keeps working. The exception names the step
(``"predict"``/``"update"``) and the batch rows, so a Monte Carlo study knows which runs failed; with
``on_failure="mark"`` the filters mark those rows in ``diverged`` instead and carry on with the others.

Wrong arguments (shapes, non-finite inputs, negative variances, unknown option names) raise ``ValueError``.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["FilterDivergedError", "CholeskyError", "NonFiniteError"]

_MAX_ROWS_SHOWN = 20


def _rows_text(rows: tuple[int, ...]) -> str:
    shown = ", ".join(str(r) for r in rows[:_MAX_ROWS_SHOWN])
    more = f", ... ({len(rows)} rows in all)" if len(rows) > _MAX_ROWS_SHOWN else ""
    return f"[{shown}{more}]"


class FilterDivergedError(np.linalg.LinAlgError):
    """Base class: the filter could not complete ``step`` for the batch ``rows``.

    Attributes
    ----------
    step : ``"predict"`` or ``"update"`` (where it happened).
    rows : tuple of the failing batch rows (0-based).
    """

    def __init__(self, message: str, *, step: str, rows: Iterable[int]):
        self.step = step
        self.rows = tuple(int(r) for r in rows)
        super().__init__(message)


class CholeskyError(FilterDivergedError):
    """A covariance needed a Cholesky factor but is not (numerically) positive definite."""

    def __init__(self, *, step: str, rows: Iterable[int], what: str = "covariance", hint: str | None = None):
        rows = tuple(int(r) for r in rows)
        if hint is None:
            hint = "Use sqrt='svd' (eigen/SVD square root, tolerates indefinite matrices) or on_failure='mark'"
        super().__init__(
            f"Cholesky factorisation of the {what} failed in {step}: not positive definite in batch rows "
            f"{_rows_text(rows)}. {hint} to mark these rows diverged and continue with the others.",
            step=step,
            rows=rows,
        )


class NonFiniteError(FilterDivergedError):
    """The model (``fx``/``hx``) or the filter arithmetic produced NaN or infinity."""

    def __init__(self, *, step: str, rows: Iterable[int], what: str):
        rows = tuple(int(r) for r in rows)
        super().__init__(
            f"non-finite {what} in {step} in batch rows {_rows_text(rows)} (the model returned NaN/inf or the "
            f"covariance overflowed). Use on_failure='mark' to mark these rows diverged and continue.",
            step=step,
            rows=rows,
        )
