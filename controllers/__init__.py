"""Controllers for the bevel-tip needle: map state estimates and time to bevel rotation speeds.

Every controller has the interface of :class:`Controller`::

    u = controller(states, t)   # states (B, 3) = [x mm, beta rad, gamma rad]; t scalar or (B,) s -> u (B,) rad/s

- :class:`FeedbackLinearization`: corrected eq. 13 of Lou, Zhang & Liang (2022) with an outer loop on eq. 14
  designed by pole placement or LQR (python-control), reference feed-forward, saturation and a singularity guard.
- :class:`BoundedFeedbackLinearization`: the same with its demand on z3 bounded below the curvature limit.
- :class:`MPC`: nonlinear model-predictive control on eq. 9 (batched single shooting, adjoint gradient,
  scipy L-BFGS-B) with the input bound and a soft bound on gamma.
- :class:`PDController`, :class:`OpenLoop`: plain baselines.
- :func:`to_normalized_action`: rad/s to the environment's action in [-1, 1] (``u = u_max * a``).

The package knows nothing of filters and imports nothing of ``needle_gym`` outside ``needle_gym.controllers``
(tests/test_imports.py).
"""

from .base import (
    DEFAULT_U_MAX,
    K_NOMINAL,
    Controller,
    Resettable,
    from_normalized_action,
    reset_controller,
    to_normalized_action,
)
from .baselines import DEFAULT_PD_GAINS, OpenLoop, PDController
from .bounded_fl import DEFAULT_RHO, BoundedFeedbackLinearization
from .feedback_linearization import (
    DEFAULT_POLES,
    FeedbackLinearization,
    FLOutput,
    linear_model,
    outer_loop_gain,
    z_coordinates,
)
from .mpc import MPC, MPC_DEFAULTS
from .references import ConstantReference, SinusoidReference, StepReference, make_reference

__all__ = [
    "Controller",
    "Resettable",
    "reset_controller",
    "FeedbackLinearization",
    "FLOutput",
    "BoundedFeedbackLinearization",
    "DEFAULT_RHO",
    "MPC",
    "MPC_DEFAULTS",
    "PDController",
    "OpenLoop",
    "ConstantReference",
    "SinusoidReference",
    "StepReference",
    "make_reference",
    "to_normalized_action",
    "from_normalized_action",
    "linear_model",
    "outer_loop_gain",
    "z_coordinates",
    "K_NOMINAL",
    "DEFAULT_U_MAX",
    "DEFAULT_POLES",
    "DEFAULT_PD_GAINS",
]
