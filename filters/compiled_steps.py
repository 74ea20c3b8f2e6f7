"""The steps of a :class:`~.sigma_point_filter.SigmaPointFilter` taken by its compiled kernel (``compiled=``, the
hook: :mod:`.kernel`; the algebra: :mod:`.compiled`), and the generic code where the kernel does not apply.

The kernel applies to a filter with a scalar measurement (``p = 1``) and, among the options, every sigma-point
setting (``alpha, beta, kappa, rho, spread``, any ``Wc >= 0``), either square root, the adaptive factor with the
paper's timing (either kind, either inflation, ``c, c1, factor_min``), Sage-Husa noise (``b``, either guard,
``R_min``, ``R_max``), VB noise and the robust update (``gate``, ``weighting``, ``huber_k``, ``dof``,
``vb_forgetting``, ``vb_iterations``, ``vb_strength``) and ``on_failure``. The generic code takes every step of a
filter with ``p > 1``, a negative weight ``Wc``, ``timing="yang"``, ``estimate_mean=True`` or ``kernel`` other than
``"auto"`` (``"lapack"``/``"vectorized"`` ask for the generic code's own kernels) or more rows than
:data:`~.kernel.COMPILED_MAX_ROWS` (there the generic code is faster), and the steps the kernel cannot
take: an input of several components, a row whose factorisation fails or whose prior or posterior is not finite
(the generic code then raises or marks it), an update whose prior was replaced since the kernel's predict.
Nothing is compiled before the first step (numba is imported then).
"""

from __future__ import annotations

import math

import numpy as np

from . import kernel
from .base import Diagnostics
from .kernel import PARALLEL_MIN_ROWS
from .sigma_points import sigma_points
from .validation import as_measurement

__all__ = ["ST", "columns", "width", "options", "CompiledKernel", "CompiledSteps"]

#: The row state's columns after ``x, P``: pending adaptive factor, Sage-Husa ``b^k``, VB ``alpha, beta``, the
#: diverged mark, ``R`` and the Sage-Husa guard's bounds.
ST = ("alpha_next", "b_pow", "vb_alpha", "vb_beta", "diverged", "R", "R_lo", "R_hi")


def columns(n: int) -> dict[str, int]:
    """First column of each field in a packed row of state dimension ``n`` (``"end"``: the width)."""
    nn = n * n
    c = {"x": 0, "P": n}
    st = n + nn
    for j, name in enumerate(ST):
        c[name] = st + j
    xp = st + len(ST)
    c.update(x_prior=xp, P_prior=xp + n, A_prior=xp + n + nn, K=xp + n + 2 * nn)
    e = xp + 2 * n + 2 * nn
    for j, name in enumerate(("e", "S", "S_inv", "factor", "stat", "nis", "gated", "weight", "status", "end")):
        c[name] = e + j
    return c


def width(n: int) -> int:
    return columns(n)["end"]


def options(cfg, w, threshold) -> np.ndarray:
    """``prm``: the options of ``cfg`` (a :class:`~.config.SigmaPointConfig`), weights ``w`` and the gate's NIS
    threshold (None: no gate) as floats, in the order the kernel (:mod:`.compiled`) reads them."""
    return np.array([
        cfg.sqrt == "svd", w.scale, w.Wm[0], w.Wc[0], w.Wm[1],
        (None, "two-segment", "three-segment").index(cfg.adaptive), cfg.c, cfg.c1, cfg.factor_min,
        cfg.inflation == "paper", cfg.noise == "sage-husa", cfg.b, cfg.guard == "fallback",
        math.inf if threshold is None else threshold, (None, "huber", "student-t").index(cfg.weighting),
        cfg.huber_k, cfg.dof, cfg.noise == "vb", cfg.vb_forgetting, cfg.vb_iterations,
    ], dtype=np.float64)


class CompiledKernel:
    """A filter's compiled steps: its options packed once, its rows packed per step (module docstring)."""

    @classmethod
    def of(cls, f, model) -> CompiledKernel | None:
        """The kernel for the filter ``f`` and the application's :class:`~.kernel.CompiledModel` ``model``, or
        None where it does not apply."""
        cfg, plan, w = f.config, f._plan, f.weights
        if model is None or f.dim_z != 1 or plan.yang_timing or cfg.estimate_mean or cfg.kernel != "auto":
            return None
        if f.batch_size > kernel.COMPILED_MAX_ROWS:  # (the generic code is faster there: kernel.py)
            return None
        if not plan.wc_nonneg or (w.Wm[1:] != w.Wm[1]).any() or (w.Wc[1:] != w.Wm[1]).any():
            return None
        return cls(f, model)

    def __init__(self, f, model):
        self.model = model
        self.B, self.n = B, n = f.batch_size, f.dim_x
        self.c = columns(n)
        rob = f._robust
        self.prm = options(f.config, f.weights, None if rob is None else rob.threshold)
        self.parallel = B >= PARALLEL_MIN_ROWS
        self.sage, self.vb = f._plan.sage, rob is not None and rob.vb
        self.paper = f._plan.paper_timing
        self.nis_given = self.sage or rob is not None
        self.gate = rob is not None and rob.threshold is not None
        self.weighting = rob is not None and rob.weighting is not None
        self.buf = None  # the last step's packed rows
        self.prior = (None, None)  # the arrays of the last prior the filter was given (identity: unchanged since)
        self.ids = ()  # the objects the filter was given from them (identity: unchanged since)
        self.Q = self.Q_of = None
        self.steps = model.steps_parallel if self.parallel else model.steps
        self.uy1 = np.zeros((1, 2))  # one filter's measurement and input (read by the kernel during its call only)
        c, nn = self.c, n * n
        self.s_x, self.s_P = slice(0, n), slice(n, n + nn)
        self.s_xp, self.s_Pp = slice(c["x_prior"], c["x_prior"] + n), slice(c["P_prior"], c["P_prior"] + nn)
        self.s_R = slice(c["R"], c["R"] + 1)
        self.s_a, self.s_b = slice(c["vb_alpha"], c["vb_alpha"] + 1), slice(c["vb_beta"], c["vb_beta"] + 1)
        self.c_alpha, self.c_bpow = c["alpha_next"], c["b_pow"]
        self.shape_P, self.shape_R, self.shape_buf = (B, n, n), (B, 1, 1), (B, c["end"])

    def _same(self, f) -> bool:
        """The filter's arrays are still the ones the last step gave it (nothing replaced since)."""
        ids = self.ids
        if not (f.x is ids[0] and f.P is ids[1] and f.R is ids[2] and f.diverged is ids[3]
                and f._alpha_next is ids[4]):
            return False
        if f._sh is not None and f._sh.b_pow is not ids[5]:
            return False
        return not self.vb or (f._robust.alpha is ids[6] and f._robust.beta is ids[7])

    def _inputs(self, f, mode):
        """The packed rows: the last step's, or rebuilt from the filter's arrays where they were replaced."""
        buf = self.buf
        if buf is not None and self._same(f):
            return buf
        B, n, c = self.B, self.n, self.c
        inp = np.zeros((B, c["end"])) if buf is None else buf.copy()
        if mode != 2:
            inp[:, 0:n] = f.x
            inp[:, n:n + n * n] = f.P.reshape(B, n * n)
        inp[:, c["alpha_next"]] = 1.0 if f._alpha_next is None else f._alpha_next
        inp[:, c["diverged"]] = f.diverged
        inp[:, c["R"]] = np.broadcast_to(f.R, (B, 1, 1))[:, 0, 0]
        sh = f._sh
        if sh is not None:
            inp[:, c["b_pow"]] = sh.b_pow
            inp[:, c["R_lo"]] = np.broadcast_to(sh.lo, (B, 1, 1))[:, 0, 0]
            inp[:, c["R_hi"]] = np.broadcast_to(sh.hi, (B, 1, 1))[:, 0, 0]
        if self.vb:
            inp[:, c["vb_alpha"]] = f._robust.alpha[:, 0]
            inp[:, c["vb_beta"]] = f._robust.beta[:, 0]
        return inp

    def _io(self, f, mode, y, u):
        """``uy (B, 2)``: the measurement and the input of each row, or None where the generic code must run."""
        B = self.B
        if B == 1 and (type(y) is float or not mode & 2) and (u is None or type(u) is float):
            yv = y if mode & 2 else 0.0
            uv = 0.0 if u is None else u
            if not (uv - uv == 0.0 and (yv - yv == 0.0 or yv != yv)):
                return None  # inf or NaN: the generic code raises
            if u is not None:
                f._m = 1
            uy = self.uy1
            uy[0, 0] = yv
            uy[0, 1] = uv
            return uy
        uy = np.zeros((B, 2))
        if mode & 2:
            uy[:, 0] = as_measurement(y, B, 1)[0][:, 0]
        if mode & 1:
            u3 = f._input(u)
            if u3 is not None:
                if u3.shape[2] != 1:
                    return None
                uy[:, 1] = u3[:, 0, 0]
        return uy

    def run(self, f, mode: int, y=None, u=None) -> bool:
        """One ``predict`` (``mode=1``), ``update`` (2) or both (3) of ``f`` by the kernel; False (nothing changed)
        where the generic code must take it."""
        if mode == 2 and not (f._kprior and (f._lazy_prior is self.buf or (
                f._x_prior is self.prior[0] and f._P_prior is self.prior[1]))):
            return False
        uy = self._io(f, mode, y, u)
        if uy is None:
            return False
        if f.Q is not self.Q_of:
            self.Q_of, self.Q = f.Q, np.ascontiguousarray(np.reshape(f.Q, (-1, self.n, self.n)), dtype=np.float64)
        inp = self._inputs(f, mode)
        out = np.empty(self.shape_buf)
        bad = self.steps(mode, inp, self.Q, uy, self.prm, self.model.theta, out, 0, inp.shape[0])
        if bad:
            return False
        self._commit(f, out, mode)
        return True

    def prior_of(self, out) -> tuple[np.ndarray, np.ndarray]:
        """``(x-, P-)`` of the packed rows ``out`` as arrays (views), remembered as the prior the kernel gave."""
        self.prior = out[:, self.s_xp], out[:, self.s_Pp].reshape(self.shape_P)
        return self.prior

    def _commit(self, f, out, mode):
        # the arrays the filter is given are views of ``out``; each costs about 0.2-0.4 us, as much as a tenth of a
        # small filter's step, so the prior after a whole step is made only when it is read (CompiledSteps)
        if mode & 1:
            f._sigmas_f = f._A_prior = f._spread = None
            f._kprior = True
            f._alpha_next = None
            if mode == 3:
                f._lazy_prior = out
            else:
                f._lazy_prior = None
                f._x_prior, f._P_prior = xp, Pp = self.prior_of(out)
        sh = rob = None
        if mode & 2:
            f.x = f.x_post = x = out[:, self.s_x]
            f.P = f.P_post = P = out[:, self.s_P].reshape(self.shape_P)
            f._pending = out
            if self.paper:
                if self.B == 1:
                    f._alpha_next = out[:, self.c_alpha] if out[0, self.c_alpha] < 1.0 else None
                else:
                    a = out[:, self.c_alpha]
                    f._alpha_next = a if (a < 1.0).any() else None
            if self.sage:
                f.R = out[:, self.s_R].reshape(self.shape_R)
                sh = f._sh.b_pow = out[:, self.c_bpow]
            if self.vb:
                r = f._robust
                rob = r.alpha, r.beta = out[:, self.s_a], out[:, self.s_b]
                f.R = out[:, self.s_R].reshape(self.shape_R)
        else:
            f.x, f.P = x, P = xp, Pp
            sh = None if f._sh is None else f._sh.b_pow
            rob = (f._robust.alpha, f._robust.beta) if self.vb else None
        self.buf = out
        self.ids = (x, P, f.R, f.diverged, f._alpha_next, sh, *(rob or (None, None)))

    def prior_points(self):
        """``(sigmas_f (B, k, n), A (B, n, n))`` of the kernel's last predict."""
        B, n, c = self.B, self.n, self.c
        out = self.buf
        A = out[:, c["A_prior"]:c["A_prior"] + n * n].reshape(B, n, n)
        return sigma_points(np.ascontiguousarray(out[:, c["x_prior"]:c["x_prior"] + n]), A, self.prm[1]), A

    def diagnostics(self, out, previous: Diagnostics) -> Diagnostics:
        """The :class:`~.base.Diagnostics` of the update that wrote ``out``."""
        B, n, c = self.B, self.n, self.c

        def col(name):
            return out[:, c[name]:c[name] + 1]

        paper = self.paper
        return Diagnostics(
            K=out[:, c["K"]:c["K"] + n].reshape(B, n, 1), y=col("e"), S=col("S").reshape(B, 1, 1),
            S_inv=col("S_inv").reshape(B, 1, 1),
            adaptive_factor=out[:, c["factor"]] if paper else previous.adaptive_factor,
            residual_statistic=out[:, c["stat"]] if paper else previous.residual_statistic,
            gated=out[:, c["gated"]] != 0.0 if self.gate else None,
            weight=out[:, c["weight"]] if self.weighting else None,
            nis_given=out[:, c["nis"]] if self.nis_given else None)


def _lazy_prior_attribute(name: str, doc: str) -> property:
    """The prior attribute ``name`` (``_x_prior`` or ``_P_prior``), made arrays from the kernel's packed rows first
    if they are still pending (read or replaced alike)."""

    def get(self):
        if self._lazy_prior is not None:
            self._make_prior()
        return getattr(self, name)

    def set_(self, value):
        if self._lazy_prior is not None:
            self._make_prior()
        setattr(self, name, value)

    return property(get, set_, doc=doc)


class CompiledSteps:
    """Mixin of :class:`~.sigma_point_filter.SigmaPointFilter`: its steps by the compiled kernel ``self._kernel``
    where it applies, and the kernel's prior points and diagnostics made arrays when they are asked for."""

    _kprior = False  # the prior of the last predict is the kernel's (its points are made when asked for)
    _lazy_prior = None  # the kernel's packed rows whose prior x-, P- is not made arrays yet (made when read)
    _x_prior = _P_prior = None

    def _make_prior(self) -> None:
        out, self._lazy_prior = self._lazy_prior, None
        self._x_prior, self._P_prior = self._kernel.prior_of(out)

    x_prior = _lazy_prior_attribute("_x_prior", "The prior mean ``(B, n)`` of the last predict.")
    P_prior = _lazy_prior_attribute("_P_prior", "The prior covariance ``(B, n, n)`` of the last predict.")

    @property
    def sigmas_f(self) -> np.ndarray | None:
        """The prior sigma points ``(B, k, n)`` of the last predict (redrawn from ``(x-, P-)``)."""
        if self._sigmas_f is None and self._kprior:
            self._sigmas_f, self._A_prior = self._kernel.prior_points()
        return self._sigmas_f

    @sigmas_f.setter
    def sigmas_f(self, X: np.ndarray | None) -> None:
        self._sigmas_f = X
        self._kprior = False

    @property
    def diagnostics(self) -> Diagnostics:
        """The :class:`needle_gym.filters.base.Diagnostics` of the last update."""
        if self._pending is not None:  # the kernel's packed rows, as arrays
            self._diagnostics = self._kernel.diagnostics(self._pending, self._diagnostics)
            self._pending = None
        return self._diagnostics

    @property
    def compiled_kernel(self) -> CompiledKernel | None:
        """The compiled kernel in use (``compiled=``; None: the generic code takes every step)."""
        return self._kernel
