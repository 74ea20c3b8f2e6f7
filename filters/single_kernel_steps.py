"""The steps of a :class:`~.sigma_point_filter.SigmaPointFilter` taken by its single-filter kernel
(``single_kernel=``, the interface: :mod:`.kernel`), chosen at construction: the kernel's predict and measurement
moments, the rest of the update (the Sage-Husa step, the adaptive factor) on Python floats by the same functions
as the batched code. Each method returns False where the kernel cannot take the step; the batched code then does.
"""

from __future__ import annotations

import math

import numpy as np

from .adaptive import adaptive_factor, inflation_scale, residual_statistic
from .base import Diagnostics
from .validation import as_measurement

__all__ = ["SingleKernelSteps"]


class SingleKernelSteps:
    """Mixin of :class:`~.sigma_point_filter.SigmaPointFilter`: its steps by the single kernel ``self._single``,
    and the kernel's prior and diagnostics made arrays when they are asked for."""

    @property
    def sigmas_f(self) -> np.ndarray | None:
        """The prior sigma points ``(B, k, n)`` of the last predict (redrawn from ``(x-, P-)``)."""
        if self._sigmas_f is None and self._prior is not None:
            self._sigmas_f, self._A_prior = self._prior.arrays()
        return self._sigmas_f

    @sigmas_f.setter
    def sigmas_f(self, X: np.ndarray | None) -> None:
        self._sigmas_f = X
        self._prior = None

    @property
    def diagnostics(self) -> Diagnostics:
        """The :class:`needle_gym.filters.base.Diagnostics` of the last update."""
        if self._pending is not None:  # the single kernel's floats, as arrays
            self._diagnostics = Diagnostics.of_one(*self._pending, previous=self._diagnostics)
            self._pending = None
        return self._diagnostics

    def _predict_single(self, u) -> bool:
        """:meth:`predict` by the single kernel (chosen at construction); False where it cannot take the step
        (a diverged row, an input of several components, a failed factorisation): then the batched code does."""
        if type(u) is float and math.isfinite(u) and self._m in (None, 1):
            uf = u  # one number, checked; an array is made only if the batched code runs
        else:
            u3 = self._input(u)
            uf = None if u3 is None else (u3.item() if u3.size == 1 else u3)
        if self._any_diverged or type(uf) is np.ndarray:
            return False
        alpha = self._alpha_next
        scale = None if alpha is None else inflation_scale(alpha.item(), self._plan.inflation)
        prior = self._single.predict(self.fx, self.x, self.P, self.Q, scale, uf)
        if prior is None:
            return False
        if uf is not None:
            self._m = 1
        self._sigmas_f = self._A_prior = self._spread = None
        self._prior = prior
        self.x = self.x_prior = prior.x
        self.P = self.P_prior = prior.P
        self._alpha_next = None
        return True

    def _update_by_kernel(self, y) -> bool:
        """:meth:`update` by the single kernel; False for a NaN measurement or a prior replaced since the kernel's
        predict (then the batched code runs)."""
        prior = self._prior
        if prior is None:
            return False
        if prior.x is not self.x_prior or prior.P is not self.P_prior:
            self.sigmas_f  # noqa: B018  (x- or P- were replaced since the kernel's predict: the batched code)
            self._prior = None
            return False
        if type(y) is float and math.isfinite(y):
            self._update_single(prior, y)
            return True
        yv, skip = as_measurement(y, self._B, self._p)
        if skip is not None:
            return False
        self._update_single(prior, yv.item())
        return True

    def _update_single(self, prior, yv: float) -> None:
        """:meth:`update` through the single kernel: its measurement moments and gain update, the Sage-Husa
        step and the adaptive factor on Python floats (the same functions as the batched code)."""
        kern = self._single
        y_pred, pzz, Pxy = kern.measure(self.hx, prior)
        nis0 = None
        if self._plan.sage:  # the predictive NIS (Diagnostics.nis): against R before this update
            v0 = yv - y_pred if not self._plan.estimate_mean else yv - y_pred - self.r.item()
            nis0 = v0 * v0 / (pzz + self.R.item())
        R, r, e = self._noise(yv - y_pred, pzz, True)
        pyy = pzz + R  # eq. 41
        sinv = 1.0 / pyy
        x, P, K = kern.correct(prior, Pxy, sinv, e)  # eqs. 44-46
        f = dV = None
        if self._plan.paper_timing:  # eqs. 47-49, used at the next predict
            dV = residual_statistic(e, pyy)
            f = adaptive_factor(dV, *self._plan.factor_args)
            self._alpha_next = np.array([f]) if f < 1.0 else None
        if self._plan.sage:
            self.R = np.array(R).reshape(1, 1, 1)
            self._sh.advance_one()
            if r is not None:
                self.r = np.array(r).reshape(1, 1)
        self._pending = (K, e, pyy, sinv, f, dV, nis0)
        self.x = self.x_post = x
        self.P = self.P_post = P
