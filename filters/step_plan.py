"""What a sigma-point filter derives once from its (frozen) config, its weights and its dimensions: the path of
each step, chosen at construction (:class:`~.sigma_point_filter.SigmaPointFilter`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import linalg
from .config import SigmaPointConfig
from .sigma_points import SigmaPointWeights, offset_matrix
from .unscented import BATCH_LAST_MIN, expand_weights

__all__ = ["StepPlan"]


@dataclass(frozen=True, eq=False)
class StepPlan:
    """The code path of a filter's steps.

    ``svd``: the SVD square root (eqs. 24-25; else Cholesky); ``jacobi``: by the vectorised Jacobi kernel, whose
    factorisation of ``P-`` starts from the eigenvectors of ``P`` found in the same predict (``P-`` is close to
    ``P``; about a third of the rotations saved; only within one step, so ``P`` itself always starts from the
    identity); ``kernel``: the linear-algebra kernel option; ``yang_timing`` / ``paper_timing``: where the
    adaptive factor acts (eqs. 47-49), ``inflation`` and ``factor_args`` its form; ``sage``: Sage-Husa noise;
    ``estimate_mean``: the noise mean too; ``scale``, ``E`` (offsets), ``wc_nonneg`` (all ``Wc >= 0``),
    ``Wc_b`` (the weights for batch-last memory, or None) and ``y_shape`` ``(B, k, p)``.
    """

    svd: bool
    jacobi: bool
    kernel: str
    yang_timing: bool
    paper_timing: bool
    inflation: str
    factor_args: tuple
    sage: bool
    estimate_mean: bool
    scale: float
    E: np.ndarray
    wc_nonneg: bool
    Wc_b: np.ndarray | None
    y_shape: tuple[int, int, int]

    @classmethod
    def of(cls, cfg: SigmaPointConfig, w: SigmaPointWeights, B: int, n: int, p: int) -> StepPlan:
        svd = cfg.sqrt == "svd"
        adaptive = cfg.adaptive is not None
        return cls(svd=svd, jacobi=svd and linalg.uses_vectorized(cfg.kernel, B, n, "eigh"), kernel=cfg.kernel,
                   yang_timing=adaptive and cfg.timing == "yang", paper_timing=adaptive and cfg.timing == "paper",
                   inflation=cfg.inflation, factor_args=(cfg.adaptive, cfg.c, cfg.c1, cfg.factor_min),
                   sage=cfg.noise == "sage-husa", estimate_mean=cfg.estimate_mean, scale=w.scale,
                   E=offset_matrix(n, w.scale), wc_nonneg=bool((w.Wc >= 0).all()),
                   Wc_b=expand_weights(w.Wc, B) if B >= BATCH_LAST_MIN else None, y_shape=(B, w.num_sigmas, p))
