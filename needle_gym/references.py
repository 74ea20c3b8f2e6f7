"""Reference signals for the tip offset x: a callable ``ref(t) -> array (..., 4)`` of ``[r, r', r'', r''']``.

This is the protocol of :mod:`controllers.references` (whose classes these extend): any such callable can be
given to a controller. The env also needs ``at(t) -> (r, r')`` at a scalar time, a cheap path it calls every
step; the three references here have it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.references import ConstantReference, SinusoidReference

__all__ = ["Regulate", "Step", "Sinusoid", "make_reference", "REFERENCES"]


@dataclass(frozen=True)
class Regulate(ConstantReference):
    """Hold the tip on the plane x = ``value`` (mm); the paper's task uses 0."""

    def at(self, t: float) -> tuple[float, float]:
        """``(r, r')`` at a scalar time."""
        return self.value, 0.0


@dataclass(frozen=True)
class Step:
    """Target ``before`` (mm) until ``t_step`` (s), then ``after``; derivatives are zero (no feed-forward)."""

    before: float = 0.0
    after: float = 2.0
    t_step: float = 40.0

    def __call__(self, t):
        t = np.asarray(t, dtype=np.float64)
        out = np.zeros(t.shape + (4,))
        out[..., 0] = np.where(t < self.t_step, self.before, self.after)
        return out

    def at(self, t: float) -> tuple[float, float]:
        return (self.before if t < self.t_step else self.after), 0.0


@dataclass(frozen=True)
class Sinusoid(SinusoidReference):
    """Slow sinusoid ``r = offset + amplitude sin(2 pi t / period + phase)`` (mm, s); defaults 0.5 mm, 80 s."""

    def at(self, t: float) -> tuple[float, float]:
        w = 2.0 * math.pi / self.period
        ph = w * math.fmod(t, self.period) + self.phase
        return self.offset + self.amplitude * math.sin(ph), self.amplitude * w * math.cos(ph)


REFERENCES = {"regulate": Regulate, "step": Step, "sinusoid": Sinusoid}


def make_reference(reference) -> Regulate | Step | Sinusoid:
    """A reference object from a name in :data:`REFERENCES` or an object with ``__call__(t)`` and ``at(t)``."""
    if isinstance(reference, str):
        if reference not in REFERENCES:
            raise ValueError(f"reference must be one of {sorted(REFERENCES)} or a reference object, got {reference!r}")
        return REFERENCES[reference]()
    if callable(reference) and hasattr(reference, "at"):
        return reference
    raise ValueError(
        f"reference must be one of {sorted(REFERENCES)} or an object with __call__(t) and at(t), got {reference!r}"
    )
