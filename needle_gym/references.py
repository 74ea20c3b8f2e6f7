"""Reference signals for the tip offset x: a callable ``ref(t) -> array (..., 4)`` of ``[r, r', r'', r''']``.

This is the protocol the controllers rely on (``controllers`` does not import this module): any callable that
returns the reference and its first three time derivatives can be passed to a controller or to the env.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Regulate", "Step", "Sinusoid", "make_reference", "REFERENCES"]


@dataclass(frozen=True)
class Regulate:
    """Hold the tip on the plane x = ``target`` (mm); the paper's task uses target 0."""

    target: float = 0.0

    def __call__(self, t):
        t = np.asarray(t, dtype=np.float64)
        out = np.zeros(t.shape + (4,))
        out[..., 0] = self.target
        return out

    def value(self, t: float) -> tuple[float, float]:
        """``(r, r')`` at a scalar time, cheap (used every env step)."""
        return self.target, 0.0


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

    def value(self, t: float) -> tuple[float, float]:
        return (self.before if t < self.t_step else self.after), 0.0


@dataclass(frozen=True)
class Sinusoid:
    """Slow sinusoid ``r = offset + amplitude sin(2 pi t / period)`` (mm, s)."""

    amplitude: float = 1.0
    period: float = 60.0
    offset: float = 0.0

    def __call__(self, t):
        t = np.asarray(t, dtype=np.float64)
        w = 2.0 * math.pi / self.period
        s, c = np.sin(w * t), np.cos(w * t)
        a = self.amplitude
        return np.stack([self.offset + a * s, a * w * c, -a * w * w * s, -a * w**3 * c], axis=-1)

    def value(self, t: float) -> tuple[float, float]:
        w = 2.0 * math.pi / self.period
        return self.offset + self.amplitude * math.sin(w * t), self.amplitude * w * math.cos(w * t)


REFERENCES = {"regulate": Regulate, "step": Step, "sinusoid": Sinusoid}


def make_reference(reference) -> Regulate | Step | Sinusoid:
    """A reference object from a name in :data:`REFERENCES` or an object with ``__call__`` and ``value``."""
    if isinstance(reference, str):
        if reference not in REFERENCES:
            raise ValueError(f"reference must be one of {sorted(REFERENCES)} or a reference object, got {reference!r}")
        return REFERENCES[reference]()
    if callable(reference) and hasattr(reference, "value"):
        return reference
    raise ValueError(
        f"reference must be one of {sorted(REFERENCES)} or an object with __call__(t) and value(t), got {reference!r}"
    )
