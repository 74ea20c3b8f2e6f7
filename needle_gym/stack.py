"""The recommended stack for unknown conditions: one filter, one controller, one set of gains for every scenario.

A user rarely knows the tissue's curvature or how good today's ultrasound is. :func:`recommended` hands them one
setup that was tuned for not knowing either:

* the filter: ``robust-ukf`` (NIS gate, Huber weights, variational-Bayes measurement noise;
  :mod:`needle_gym.filters.presets`)
  estimating the curvature as a state (``estimate_curvature=True``, state ``[x, beta, gamma, log k']``), told what
  the scenario says about the start (``start_prior="scenario"``,
  :func:`needle_gym.estimation.estimator.start_covariance`)
  with its process noise ``Q`` scaled by the record's ``Q_scale``;
* the controller: :class:`needle_gym.controllers.BoundedFeedbackLinearization` fed the filter's ``k_hat`` (certainty
  equivalence), a triple pole scheduled on ``k_hat`` (``schedule``: the poles scale with ``(k_hat / k)^a``) and the
  curvature-limit bound ``rho``.

The four numbers (pole, ``rho``, ``schedule``, ``Q_scale``) are one set for every scenario and curvature ratio,
tuned jointly on validation seeds by ``needle-gym tune-stack`` (:mod:`needle_gym.studies.stack_tuning`), which writes
:data:`RECORD` (installed with the package). The controller saturates at the ``u_max`` asked for and the env
is built with it; the gains are those of the record's set tuned at the ``u_max`` nearest in log scale (sets at
0.5 rad/s, the default, and at 0.01 rad/s: a bevel turned 50x slower needs slower poles).
"""

from __future__ import annotations

import json
import math
import os

__all__ = ["RECORD", "FILTER", "recommended", "stack_env_kwargs", "stack_controller", "load_gains"]

_HERE = os.path.dirname(os.path.abspath(__file__))
#: the tuned gains of the stack (JSON, written by ``needle-gym tune-stack``; package data)
RECORD = os.path.join(_HERE, "recommended_gains.json")
#: the stack's filter preset
FILTER = "robust-ukf"
_GAIN_KEYS = ("pole", "rho", "schedule", "Q_scale")


def _check_u_max(u_max) -> float:
    real = isinstance(u_max, (int, float)) and not isinstance(u_max, bool)
    if not (real and math.isfinite(u_max) and u_max > 0):
        raise ValueError(f"u_max must be a finite rotation speed > 0 rad/s, got u_max={u_max!r}")
    return float(u_max)


def load_gains(u_max: float = 0.5, record: str = RECORD) -> dict:
    """The chosen gains ``{"pole", "rho", "schedule", "Q_scale"}`` of the record's gain set tuned at the ``u_max``
    nearest to ``u_max`` in log scale; ``ValueError`` naming the file if it is unreadable, misses a key or holds a
    value out of range."""
    u_max = _check_u_max(u_max)
    try:
        with open(record) as f:
            rec = json.load(f)
        sets = rec["sets"]
        entry = min(sets, key=lambda e: abs(math.log(float(e["u_max"]) / u_max)))
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"cannot read the stack's gains record {record}: {err!r}") from err
    gains = entry.get("chosen") if isinstance(entry, dict) else None
    if not isinstance(gains, dict) or any(k not in gains for k in _GAIN_KEYS):
        raise ValueError(f"the stack's gains record {record} has no 'chosen' entry with {_GAIN_KEYS}")
    bad = [k for k in _GAIN_KEYS if not (isinstance(gains[k], (int, float)) and not isinstance(gains[k], bool)
                                         and math.isfinite(gains[k]) and gains[k] >= 0)]
    if bad or gains["pole"] <= 0:
        raise ValueError(f"the stack's gains record {record} holds invalid gains {gains!r}")
    return {k: float(gains[k]) for k in _GAIN_KEYS}


def stack_env_kwargs(Q_scale: float, u_max: float = 0.5) -> dict:
    """The env keyword arguments of the stack with the filter's ``Q`` scaled by ``Q_scale``."""
    return dict(obs_mode="estimate", filter=FILTER, estimate_curvature=True,
                filter_options={"Q_scale": float(Q_scale), "start_prior": "scenario"}, u_max=_check_u_max(u_max))


def stack_controller(gains: dict, u_max: float = 0.5):
    """The stack's controller for ``gains`` (``pole`` the magnitude of the triple pole at the nominal curvature,
    ``rho``, ``schedule``), saturated at ``u_max``, with ``uses_curvature=True``."""
    from needle_gym.controllers import BoundedFeedbackLinearization

    p = float(gains["pole"])
    return BoundedFeedbackLinearization(poles=(-p, -p, -p), rho=float(gains["rho"]),
                                        schedule=float(gains["schedule"]), u_max=_check_u_max(u_max),
                                        uses_curvature=True)


def recommended(u_max: float = 0.5, *, record: str = RECORD) -> tuple[dict, object]:
    """The recommended stack: ``(env_kwargs, controller)``.

    ``env_kwargs`` go as they are to ``gym.make("NeedleSteering-v0", scenario=..., **env_kwargs)``, to
    ``gym.make_vec``, to :func:`needle_gym.rl.vec_env.make_sb3_vec_env` and to
    :func:`needle_gym.studies.rollout.rollout`; ``controller(states (B, 3), t, curvature=k_hat)`` returns the
    rotation speed in rad/s (``info["estimate"]`` and ``info["curvature_estimate"]`` of the env), saturated at
    ``u_max`` (rad/s, the env's too). Its ``uses_curvature`` attribute makes ``rollout`` and
    ``evaluate_controller`` feed it ``k_hat``. The gains are the record's set tuned at the ``u_max`` nearest
    to ``u_max`` in log scale (module docstring).

    >>> from needle_gym import recommended
    >>> env_kwargs, controller = recommended()
    >>> env_kwargs["filter"], env_kwargs["estimate_curvature"]
    ('robust-ukf', True)
    """
    u_max = _check_u_max(u_max)
    gains = load_gains(u_max, record)
    return stack_env_kwargs(gains["Q_scale"], u_max), stack_controller(gains, u_max)
