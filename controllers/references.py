"""Reference trajectories for the tip's x-position, with the derivatives a tracking controller feeds forward.

A reference is any callable ``reference(t) -> array (..., 4)`` returning ``[r, r', r'', r''']`` (mm, mm/s,
mm/s^2, mm/s^3) at the times ``t`` (s). The controllers call it with a float64 array ``t`` of shape ``(B,)``
and accept a result of shape ``(B, 4)`` or ``(4,)`` (time-invariant). The environment also needs
``at(t) -> (r, r')`` at a scalar time, a cheap path it calls every step. This module is the one home of the
references (``needle_gym`` uses them): the three ready-made ones, :data:`REFERENCES` (``"regulate"``,
``"step"``, ``"sinusoid"``), have both, and :func:`make_reference` turns a name into one.

Feasibility: with insertion speed 1 mm/s, ``x' = sin(beta)`` and ``x'' = k cos(beta) sin(gamma)``, so a
reference with ``|r'| >= 1`` or ``|r''| >= k`` (k = 1/122 mm^-1 nominal) cannot be followed; keep well inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ConstantReference", "StepReference", "SinusoidReference", "REFERENCES", "make_reference",
           "evaluate_reference"]


def _check_finite(ref, *names: str) -> None:
    """Each field ``name`` of ``ref`` a finite real number (not a bool, complex or str): ``ValueError`` naming it."""
    for name in names:
        v = getattr(ref, name)
        a = np.asarray(v) if not isinstance(v, str) else None
        if a is None or a.dtype.kind not in "fiu" or a.ndim != 0 or not np.isfinite(a):
            raise ValueError(f"{name} must be a finite real number, got {name}={v!r}")


def _times(t) -> np.ndarray:
    """``t`` as a float64 array of finite times: ``ValueError`` naming ``t`` otherwise."""
    a = np.asarray(t)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"t must be real times in s (int or float), got dtype {a.dtype}: t={t!r:.200}")
    a = a.astype(np.float64, copy=False)
    if not np.isfinite(a).all():
        raise ValueError(f"t must be finite, got t={t!r:.200}")
    return a


@dataclass(frozen=True)
class ConstantReference:
    """Hold ``x = value`` (mm): returns ``[value, 0, 0, 0]``."""

    value: float = 0.0

    def __post_init__(self):
        _check_finite(self, "value")

    def __call__(self, t) -> np.ndarray:
        t = _times(t)
        out = np.zeros(t.shape + (4,))
        out[..., 0] = self.value
        return out

    def at(self, t: float) -> tuple[float, float]:
        """``(r, r')`` at a scalar time."""
        return self.value, 0.0


@dataclass(frozen=True)
class StepReference:
    """Target ``before`` (mm) until ``t_step`` (s), then ``after``; derivatives are zero (no feed-forward)."""

    before: float = 0.0
    after: float = 2.0
    t_step: float = 40.0

    def __post_init__(self):
        _check_finite(self, "before", "after", "t_step")

    def __call__(self, t) -> np.ndarray:
        t = _times(t)
        out = np.zeros(t.shape + (4,))
        out[..., 0] = np.where(t < self.t_step, self.before, self.after)
        return out

    def at(self, t: float) -> tuple[float, float]:
        """``(r, r')`` at a scalar time."""
        return (self.before if t < self.t_step else self.after), 0.0


@dataclass(frozen=True)
class SinusoidReference:
    """``r(t) = offset + amplitude * sin(2 pi t / period + phase)`` (mm) and its first three derivatives.

    Its second derivative peaks at ``amplitude (2 pi / period)^2``, which must stay well below the curvature
    (``1/122`` mm^-1 nominal) for the needle to follow it.
    """

    amplitude: float = 0.5
    period: float = 80.0
    offset: float = 0.0
    phase: float = 0.0

    def __post_init__(self):
        _check_finite(self, "amplitude", "offset", "phase", "period")
        if not self.period > 0:
            raise ValueError(f"period must be a finite time > 0 s, got period={self.period!r}")

    def __call__(self, t) -> np.ndarray:
        t = _times(t)
        w = 2.0 * np.pi / self.period
        ph = w * np.mod(t, self.period) + self.phase  # mod first: stays finite and accurate for huge t
        a, s, c = self.amplitude, np.sin(ph), np.cos(ph)
        return np.stack([self.offset + a * s, a * w * c, -a * w**2 * s, -a * w**3 * c], axis=-1)

    def at(self, t: float) -> tuple[float, float]:
        """``(r, r')`` at a scalar time, in Python floats."""
        w = 2.0 * math.pi / self.period
        ph = w * math.fmod(t, self.period) + self.phase
        return self.offset + self.amplitude * math.sin(ph), self.amplitude * w * math.cos(ph)


#: The ready-made references by name (``make_reference(name)`` builds one with its defaults).
REFERENCES = {"regulate": ConstantReference, "step": StepReference, "sinusoid": SinusoidReference}


def make_reference(reference):
    """A reference from a name in :data:`REFERENCES` or an object with ``__call__(t)`` and ``at(t)``."""
    if isinstance(reference, str):
        if reference not in REFERENCES:
            raise ValueError(f"reference must be one of {sorted(REFERENCES)} or a reference object, got {reference!r}")
        return REFERENCES[reference]()
    if callable(reference) and hasattr(reference, "at"):
        return reference
    raise ValueError(
        f"reference must be one of {sorted(REFERENCES)} or an object with __call__(t) and at(t), got {reference!r}"
    )


def evaluate_reference(reference, t: np.ndarray) -> np.ndarray:
    """Call ``reference(t)`` for times ``t`` of shape ``(B,)`` and return a finite float64 array ``(B, 4)``."""
    try:
        r = np.asarray(reference(t), dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"reference(t) must return a real array of shape (B, 4) or (4,); it raised {err!r}") from err
    try:
        r = np.broadcast_to(r, t.shape + (4,))
    except ValueError:
        raise ValueError(
            f"reference(t) must return [r, r', r'', r'''] with shape {t.shape + (4,)} or (4,), got shape {r.shape}"
        ) from None
    if not np.all(np.isfinite(r)):
        raise ValueError("reference(t) returned non-finite values; it must be finite [r, r', r'', r''']")
    return r
