"""The controller interface, its input checks, and the rad/s <-> normalised-action helpers.

A controller maps a batch of state estimates and the time to a batch of bevel rotation speeds::

    u = controller(states, t)      # states (B, 3) = [x (mm), beta (rad), gamma (rad)], t scalar or (B,) s
                                   # u (B,) float64, rad/s

Nothing here knows about filters or the environment: ``states`` may be the simulator's true state, a filter's
estimate, or anything else of that shape. This module imports nothing
of ``needle_gym`` outside ``needle_gym.controllers``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .needle import K_NOMINAL

__all__ = [
    "K_NOMINAL",
    "DEFAULT_U_MAX",
    "Controller",
    "Resettable",
    "reset_controller",
    "as_real",
    "check_states",
    "check_time",
    "check_positive",
    "check_curvature",
    "to_normalized_action",
    "from_normalized_action",
]


#: Default saturation of the rotation speed, rad/s. It equals the environment's default ``u_max`` (its action
#: ``a`` in [-1, 1] is applied as ``u = u_max * a``), so a controller built with defaults never asks for more
#: than the environment can give. See :class:`needle_gym.controllers.FeedbackLinearization` for why 0.5 rad/s suits the
#: default design.
DEFAULT_U_MAX = 0.5


@runtime_checkable
class Controller(Protocol):
    """Anything that maps ``(states, t)`` to rotation speeds.

    ``states``: array ``(B, 3)`` of reduced states ``[x (mm), beta (rad), gamma (rad)]`` (true or estimated).
    ``t``: time in s, a scalar or an array ``(B,)``.
    Returns ``u``: float64 array ``(B,)`` of bevel rotation speeds in rad/s.

    Stateful controllers (e.g. a recurrent RL policy) also implement ``reset(batch_size)``, see
    :class:`Resettable` and :func:`reset_controller`.
    """

    def __call__(self, states: np.ndarray, t: float | np.ndarray) -> np.ndarray: ...


@runtime_checkable
class Resettable(Protocol):
    """Optional hook of stateful controllers: forget internal state and prepare for ``batch_size`` series."""

    def reset(self, batch_size: int) -> None: ...


def reset_controller(controller: Controller, batch_size: int) -> None:
    """Call ``controller.reset(batch_size)`` if the controller has that hook; do nothing otherwise."""
    if int(batch_size) != batch_size or batch_size < 0:
        raise ValueError(f"batch_size must be an integer >= 0, got batch_size={batch_size!r}")
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset(int(batch_size))


def as_real(name: str, value) -> np.ndarray:
    """``value`` as a float64 array; ``ValueError`` naming ``name`` unless it holds real numbers (an int or float
    dtype: not bool, complex - whose imaginary part would be dropped -, str or other objects)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a real array or number, got {name}={value!r:.200} ({err})") from None
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be a real array or number (int or float), got dtype {arr.dtype}: "
                         f"{name}={value!r:.200}")
    return arr.astype(np.float64, copy=False)


def check_positive(name: str, value, what: str = "a finite number > 0") -> float:
    """Return ``float(value)`` or raise ``ValueError`` naming ``name`` unless it is a real number (not a bool or
    a string), finite and > 0."""
    try:
        arr = as_real(name, value)
    except ValueError:
        raise ValueError(f"{name} must be {what}, got {name}={value!r}") from None
    if arr.ndim != 0 or not (np.isfinite(arr) and arr > 0.0):
        raise ValueError(f"{name} must be {what}, got {name}={value!r}")
    return float(arr)


def check_states(states) -> np.ndarray:
    """Return ``states`` as a float64 array ``(B, 3)``; raise ``ValueError`` for other shapes or non-finite values."""
    arr = as_real("states", states)
    if arr.ndim != 2 or arr.shape[1] != 3:
        hint = " (for one state use states[None])" if arr.shape == (3,) else ""
        raise ValueError(
            f"states must have shape (B, 3) = [x (mm), beta, gamma (rad)] per row, got shape {arr.shape}{hint}"
        )
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(
            f"states must be finite, got states[{bad[0]}, {bad[1]}] = {arr[bad[0], bad[1]]!r}"
        )
    return arr


def check_time(t, batch_size: int) -> np.ndarray:
    """Return the time ``t`` (scalar or ``(B,)``) broadcast to a float64 array ``(B,)``; it must be finite."""
    arr = np.asarray(t)
    if np.iscomplexobj(arr) or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"t must be a real scalar or an array of shape ({batch_size},), got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    if arr.shape not in ((), (batch_size,)):
        raise ValueError(f"t must be a scalar or have shape ({batch_size},) (one time per state), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"t must be finite, got t={t!r}")
    return np.broadcast_to(arr, (batch_size,))


def check_curvature(curvature, batch_size: int) -> float | np.ndarray:
    """A curvature given at call time (1/mm): a real scalar (returned as a float) or one per row, an array
    ``(B,)`` (returned as float64); every value finite and > 0. ``ValueError`` naming ``curvature`` otherwise."""
    arr = np.asarray(curvature)
    if np.iscomplexobj(arr) or not (np.issubdtype(arr.dtype, np.number) and arr.dtype != np.bool_):
        raise ValueError(f"curvature must be a real scalar or an array of shape ({batch_size},) in 1/mm, got "
                         f"dtype {arr.dtype}: curvature={curvature!r}")
    if arr.shape not in ((), (batch_size,)):
        raise ValueError(f"curvature must be a scalar or have shape ({batch_size},) (one curvature per state row), "
                         f"got shape {arr.shape}")
    arr = arr.astype(np.float64, copy=False)
    ok = np.isfinite(arr) & (arr > 0.0)
    if not np.all(ok):
        if arr.ndim == 0:
            raise ValueError(f"curvature must be finite and > 0 (1/mm), got curvature={float(arr)!r}")
        i = int(np.flatnonzero(~ok)[0])
        raise ValueError(f"curvature must be finite and > 0 (1/mm) in every row, got curvature[{i}] = {arr[i]!r}")
    return float(arr) if arr.ndim == 0 else arr


def to_normalized_action(u, u_max: float = DEFAULT_U_MAX, *, dtype=np.float32) -> np.ndarray:
    """Scale rotation speeds ``u`` (rad/s) to the environment's action ``a = clip(u / u_max, -1, 1)``.

    The environment applies ``u = u_max * a``, so pass the environment's ``u_max``. The result has ``u``'s shape
    and ``dtype`` (float32 by default, the dtype of a Gymnasium ``Box`` action).
    """
    u_max = check_positive("u_max", u_max, "a finite rotation speed > 0 rad/s")
    u = as_real("u", u)
    if not np.all(np.isfinite(u)):
        raise ValueError(f"u must be finite, got u={u!r}")
    with np.errstate(over="ignore"):  # |u| / a tiny u_max overflows to +-inf, which the clip takes to +-1
        return np.clip(u / u_max, -1.0, 1.0).astype(dtype)


def from_normalized_action(a, u_max: float = DEFAULT_U_MAX) -> np.ndarray:
    """Inverse of :func:`to_normalized_action`: ``u = u_max * clip(a, -1, 1)`` in rad/s (float64)."""
    u_max = check_positive("u_max", u_max, "a finite rotation speed > 0 rad/s")
    a = as_real("a", a)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"a must be finite, got a={a!r}")
    return u_max * np.clip(a, -1.0, 1.0)
