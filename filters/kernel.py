"""The hook for a specialised single-filter kernel of :class:`needle_gym.filters.SigmaPointFilter` (``single_kernel=``).

For one filter (``B = 1``) with a scalar measurement NumPy's cost per call on tiny arrays outweighs the arithmetic;
an application may then supply a kernel that computes the same equations its own way (e.g. in Python floats for its
state dimension). ``single_kernel`` is a factory ``make(filter) -> SingleFilterKernel | None``, called once when
the filter is built, and only for a filter whose steps the single-filter update can take: one filter (``B = 1``), a
scalar measurement (``p = 1``), the paper's timing of the adaptive factor (not ``timing="yang"``), weights ``Wc >=
0``, no robust update or VB noise and not ``kernel="vectorized"``; any other filter runs the batched code without
asking the factory. It may read the filter's public ``batch_size``, ``dim_x``, ``dim_z``, ``config``, ``weights``,
``fx`` and ``hx``, and returns None where it does not apply (then the batched code runs every step). The filter
does the rest of the step (the Sage-Husa step, the adaptive factor) with the same functions as for a batch, and
runs the batched code for a step the kernel cannot take (a NaN measurement, a diverged row, a prior replaced
between ``predict`` and ``update``, a failed factorisation).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

__all__ = ["SingleFilterKernel", "KernelPrior"]


class KernelPrior(Protocol):
    """What :meth:`SingleFilterKernel.predict` returns: the prior ``x (1, n)``, ``P (1, n, n)`` as arrays."""

    x: np.ndarray
    P: np.ndarray

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(sigmas_f (1, k, n), A (1, n, n))``: the prior sigma points and the factor of ``P-`` they came from."""


class SingleFilterKernel(Protocol):
    """Predict and update pieces of one filter (paper sec. 3.4; the filter calls them in this order)."""

    def predict(self, fx, x: np.ndarray, P: np.ndarray, Q: np.ndarray, inflate: float | None,
                u: float | None) -> KernelPrior | None:
        """Eqs. 24-35 with ``P- = inflate * spread + Q`` (``inflate`` None: 1); None (nothing changed) when a
        factorisation failed."""

    def measure(self, hx, prior: KernelPrior) -> tuple[float, float, tuple]:
        """``(y-, P_zz, P_xy)`` (eqs. 36-37, 42): floats, ``P_xy`` a sequence of ``n``."""

    def correct(self, prior: KernelPrior, Pxy, S_inv: float, e: float) -> tuple[np.ndarray, np.ndarray, tuple]:
        """``(x (1, n), P (1, n, n), K (n floats))``: ``K = P_xy S^-1``, ``x = x- + K e``,
        ``P = P- - K P_xy^T`` symmetrised (eqs. 44-46)."""
