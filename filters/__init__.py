"""Batched sigma-point and extended Kalman filters (generic: no dependency on the needle model).

One :class:`SigmaPointFilter` covers the UKF, the SVD-UKF, the AUKF (Sage-Husa) and the adaptive SVD-UKF of
Lou, Zhang & Liang (2022) through independent options (square root, adaptive factor, noise estimator: Sage-Husa
or variational Bayes, and the outlier-robust update of :mod:`needle_gym.filters.robust`: NIS gate, Huber / Student-t
weights);
:class:`ExtendedKalmanFilter` is the baseline; :class:`MultipleModelEstimator` weighs a bank of them by their
likelihoods (a parameter known to lie on a grid). Both run ``B`` filters at once on stacked arrays
(``x (B, n)``, ``P (B, n, n)``) with batched model callables ``fx(X (B, k, n), u (B, 1, m)) -> (B, k, n)``
and ``hx(X (B, k, n)) -> (B, k, p)``; their common state and methods are :class:`BatchFilter`'s, the quantities of
the last update one :class:`Diagnostics`. :func:`make_filter` builds the named presets; :mod:`needle_gym.filters.kernel`
is the hook for the compiled (numba) kernel of the sigma-point filter (``compiled=``).
"""

from . import linalg
from .adaptive import adaptive_factor, residual_statistic, three_segment_factor, two_segment_factor
from .base import BatchFilter, Diagnostics
from .config import SigmaPointConfig
from .ekf import ExtendedKalmanFilter, central_difference_jacobian
from .errors import CholeskyError, FilterDivergedError, NonFiniteError
from .multiple_model import MultipleModelEstimator
from .presets import PAPER_DEFAULTS, list_filters, make_filter
from .robust import gate_threshold, robust_weight
from .sage_husa import fading_weight, sage_husa_update
from .sigma_point_filter import SigmaPointFilter
from .sigma_points import SigmaPointWeights, merwe_weights, sigma_points
from .unscented import gain_update, measurement_moments, moments

__all__ = [
    "SigmaPointFilter",
    "SigmaPointConfig",
    "ExtendedKalmanFilter",
    "MultipleModelEstimator",
    "BatchFilter",
    "Diagnostics",
    "make_filter",
    "list_filters",
    "PAPER_DEFAULTS",
    "CholeskyError",
    "NonFiniteError",
    "FilterDivergedError",
    "merwe_weights",
    "sigma_points",
    "SigmaPointWeights",
    "moments",
    "measurement_moments",
    "gain_update",
    "central_difference_jacobian",
    "adaptive_factor",
    "residual_statistic",
    "two_segment_factor",
    "three_segment_factor",
    "fading_weight",
    "sage_husa_update",
    "gate_threshold",
    "robust_weight",
    "linalg",
]
