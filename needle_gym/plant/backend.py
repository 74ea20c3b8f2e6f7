"""Two array namespaces for one set of formulas.

The plant's formulas are written once, component by component, against a tiny namespace ``xp`` that offers
``sin, cos, tan, sqrt, where, clip, isnan``. :data:`NUMPY` evaluates them on arrays with any leading batch
shape (the vector env, a Monte Carlo study); :data:`SCALAR` evaluates the very same code on Python floats,
which for a batch of one is about thirty times faster than NumPy's per-call overhead allows. The results agree
to the last few ulps (NumPy and libm may round ``sin`` differently), which the tests check.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

__all__ = ["NUMPY", "SCALAR"]


def _where(cond, a, b):
    return a if cond else b


def _clip(v, lo, hi):
    return lo if v < lo else hi if v > hi else v


NUMPY = SimpleNamespace(
    name="numpy", sin=np.sin, cos=np.cos, tan=np.tan, sqrt=np.sqrt, where=np.where, clip=np.clip,
    isnan=np.isnan, abs=np.abs, exp=np.exp,
)
SCALAR = SimpleNamespace(
    name="scalar", sin=math.sin, cos=math.cos, tan=math.tan, sqrt=math.sqrt, where=_where, clip=_clip,
    isnan=math.isnan, abs=abs, exp=math.exp,
)
