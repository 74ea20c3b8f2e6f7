"""What the envs accept, checked in one place: actions, reset seeds and options, numeric settings.

The single env (:class:`~needle_gym.envs.single.NeedleSteeringEnv`), the native vector env and the SB3 adapter read
their inputs through these functions, so that a misuse gets the same ``TypeError`` / ``ValueError`` everywhere, naming
the argument, the value and what is allowed:

* an action is a real number in [-1, 1] (values outside are clipped): a float or int, or an array of them of
  shape ``(1,)`` for one env, ``(N,)`` or ``(N, 1)`` for N envs. Strings (``"0.3"``), complex numbers, bools and
  objects are refused (``TypeError``), as are NaN and infinity (``ValueError``). The check of the usual float array
  ``(1,)`` is one type lookup (about 80 ns a step, 1-2 % of a single env step); other inputs take one
  ``dtype.kind`` test.
* ``reset(options=...)``: ``None`` or a dict with the keys :data:`RESET_OPTIONS` (``"start_state"``: the true
  start ``[x (mm), beta, gamma (rad)]``, 3 finite numbers, or ``(N, 3)`` for N envs); the vector env also takes
  Gymnasium's ``"reset_mask"`` (a bool array ``(N,)``: reset only those envs). A start outside the safe region
  (``|x| > x_limit`` or an angle beyond ``angle_limit``) is a ``ValueError``: its episode would end before its first
  step, and its observation could leave ``observation_space``. A ragged nesting (``[0.1, [0.2]]``) as an action
  or start state is a ``ValueError`` naming it.
* ``reset(seed=...)`` (:func:`parse_seed`): None or an int >= 0; the vector env also takes one int >= 0 / None per
  env. Else ``ValueError`` (Gymnasium's own seeding would raise ``gymnasium.error.Error``).
* a numeric constructor setting (``dt``, ``u_max``, ...: :func:`needle_gym.plant.checks.real_setting`) is a real number
  (``TypeError``
  for a string, None, a bool, a complex number or a container, naming the setting), finite (``ValueError``); its
  range is checked where it is defined (:class:`~needle_gym.plant.step.PlantConfig`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from needle_gym.plant.checks import check_safe_start

__all__ = ["RESET_OPTIONS", "VECTOR_RESET_OPTIONS", "parse_action", "parse_actions", "parse_seed", "reset_options"]

#: the reset options of the single env
RESET_OPTIONS = ("start_state",)
#: the reset options of the vector env (Gymnasium's partial reset ``reset_mask`` too)
VECTOR_RESET_OPTIONS = RESET_OPTIONS + ("reset_mask",)
_REAL_KINDS = "fiu"  # numpy dtype kinds of real numbers: float, signed and unsigned int (not bool, complex, str)
#: scalar types of a float array's element: a set of types (hashed by identity) costs ~80 ns a step, where
#: ``dtype.kind`` or a set of dtypes (hashed by value) cost ~250-330 ns
_FLOAT_SCALARS = frozenset((np.float16, np.float32, np.float64))
_ALLOWED = "a real number in [-1, 1] (float or int; values outside are clipped)"


def _as_array(name: str, value) -> np.ndarray:
    """``np.asarray(value)``, with NumPy's error for a ragged nesting (``[0.1, [0.2]]``) naming ``name``."""
    try:
        return np.asarray(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be {_ALLOWED} or an array of them, got the ragged {name}={value!r}: "
                         f"{err}") from None


def _refuse_kind(name: str, value, arr: np.ndarray):
    raise TypeError(f"{name} must be {_ALLOWED} or an array of them, got {name}={value!r} "
                    f"(a {type(value).__name__}, dtype {arr.dtype}): strings, complex numbers, bools and objects "
                    "are not actions")


def parse_action(action) -> float:
    """The single env's one action component as a float (``TypeError`` for a non-real value, ``ValueError`` for
    a wrong size or a non-finite value)."""
    x = action[0] if type(action) is np.ndarray and action.shape == (1,) else None
    if type(x) in _FLOAT_SCALARS:  # the fast path: a float array (1,), as from action_space.sample()
        a = float(x)
    else:
        arr = _as_array("action", action)
        if arr.dtype.kind not in _REAL_KINDS:
            _refuse_kind("action", action, arr)
        if arr.size != 1:
            raise ValueError(f"action must hold exactly 1 value, {_ALLOWED}, got shape {arr.shape}: {action!r}")
        a = float(arr.reshape(-1)[0])
    if not math.isfinite(a):
        raise ValueError(f"action must be a finite number in [-1, 1] (values outside are clipped), got {action!r}")
    return a


def parse_actions(actions, n: int) -> np.ndarray:
    """The actions of ``n`` envs as a new float64 array ``(n,)`` (``(n,)`` or ``(n, 1)`` accepted; errors as
    :func:`parse_action`, naming the rows that are not finite)."""
    if type(actions) is np.ndarray and actions.dtype.type in _FLOAT_SCALARS and actions.shape in ((n,), (n, 1)):
        a = actions  # the fast path: a float array of the right shape (as from action_space.sample())
    else:
        a = _as_array("actions", actions)
        if a.dtype.kind not in _REAL_KINDS:
            _refuse_kind("actions", actions, a)
    if a.shape not in ((n,), (n, 1)):
        raise ValueError(f"actions must have shape ({n}, 1) or ({n},), one action per env ({_ALLOWED}), "
                         f"got shape {a.shape}")
    a = a.reshape(n).astype(np.float64)
    if not np.isfinite(a).all():
        raise ValueError(f"actions must be finite numbers in [-1, 1] (clipped), got non-finite rows "
                         f"{np.flatnonzero(~np.isfinite(a)).tolist()}")
    return a


def _is_seed(s) -> bool:
    return isinstance(s, (int, np.integer)) and not isinstance(s, (bool, np.bool_)) and s >= 0


def parse_seed(seed, n: int | None = None):
    """``reset(seed=...)``: the single env's (``n`` None) ``None`` or an int >= 0, returned as is; the vector env's
    ``None``, an int >= 0 (env i gets ``seed + i``) or ``n`` ints >= 0 / None (one per env), returned as a list of
    ``n`` seeds. Anything else is a ``ValueError`` naming ``seed`` (where Gymnasium's seeding raises its own
    ``gymnasium.error.Error``)."""
    if seed is None:
        return None if n is None else [None] * n
    if _is_seed(seed) and n is None:
        return int(seed)  # a NumPy integer too: Gymnasium's seeding takes a Python int only
    if _is_seed(seed):
        return [int(seed) + i for i in range(n)]
    if n is not None and isinstance(seed, (list, tuple, np.ndarray)):
        seeds = list(seed)
        if len(seeds) == n and all(s is None or _is_seed(s) for s in seeds):
            return [None if s is None else int(s) for s in seeds]
    allowed = "None or an int >= 0" + ("" if n is None else f" (env i gets seed + i) or {n} ints >= 0 / None "
                                                             "(one per env)")
    raise ValueError(f"seed must be {allowed}, got seed={seed!r}")


def reset_options(options, n: int | None = None, limits: tuple[float, float] | None = None):
    """Check ``reset(options=...)``; return ``(start_state, reset_mask)``, each None if not given.

    ``n`` None: the single env (``start_state`` (3,)); else the vector env of ``n`` envs (``start_state`` (3,) or
    ``(n, 3)``, returned as ``(n, 3)``; ``reset_mask`` a bool array ``(n,)``). ``limits``: the env's
    ``(x_limit, angle_limit)``, which a start state must respect."""
    if options is None:
        return None, None
    allowed = RESET_OPTIONS if n is None else VECTOR_RESET_OPTIONS
    if not isinstance(options, Mapping):
        raise TypeError(f"options must be None or a dict with keys {allowed}, got options={options!r} "
                        f"(a {type(options).__name__})")
    unknown = [k for k in options if k not in allowed]
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown} in options={options!r}: the allowed keys are {allowed} "
                         "('start_state': the true start [x (mm), beta, gamma (rad)])")
    start = mask = None
    if options.get("start_state") is not None:
        value = options["start_state"]
        s0 = _as_array("options['start_state']", value)
        want = "3 finite numbers [x, beta, gamma]" + ("" if n is None else f", or ({n}, 3) for one start per env")
        if s0.dtype.kind not in _REAL_KINDS:
            raise TypeError(f"options['start_state'] must be {want}, got {value!r} (dtype {s0.dtype})")
        if s0.shape != (3,) and (n is None or s0.shape != (n, 3)):
            raise ValueError(f"options['start_state'] must be {want}, got shape {s0.shape}: {value!r}")
        s0 = s0.astype(np.float64)
        if not np.isfinite(s0).all():
            raise ValueError(f"options['start_state'] must be {want}, got non-finite values: {value!r}")
        if limits is not None:
            check_safe_start("options['start_state']", s0, value, limits)
        start = s0 if n is None else np.broadcast_to(s0, (n, 3))
    if n is not None and options.get("reset_mask") is not None:
        value = options["reset_mask"]
        m = np.asarray(value)
        if m.dtype.kind != "b" or m.shape != (n,):
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},) (True: reset that env), "
                             f"got {value!r}")
        mask = m
    return start, mask
