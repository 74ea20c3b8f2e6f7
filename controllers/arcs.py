"""Geometry of a bevel-tip needle in 3-D: its tip frame in the Euler angles of eq. 6, and constant-curvature arcs.

With ``q = [x, y, z, alpha, beta, gamma]`` (eq. 6), the tip's unit heading is

    t = (sin beta, -cos beta sin alpha, cos beta cos alpha)

and the bevel makes the needle curve toward ``n(gamma) = sin gamma e_beta + cos gamma e_alpha`` with

    e_beta = dt/dbeta = (cos beta, sin beta sin alpha, -sin beta cos alpha),
    e_alpha = (dt/dalpha) / cos beta = (0, -cos alpha, -sin alpha),

an orthonormal frame ``(t, e_alpha, e_beta)``: differentiating ``t`` along eq. 6 gives ``dt/ds = k n(gamma)`` (tested
numerically). A duty-cycled insertion (Minhas et al. 2007) follows an arc of any curvature from 0 to ``k`` in the
plane of ``t`` and ``n(gamma)``. Every function takes stacked arrays with a leading batch axis.
"""

from __future__ import annotations

import numpy as np

__all__ = ["tip_frame", "bevel_angle", "arc_to", "arc_points", "heading_cosine", "normal_basis", "polyline_clear"]


def tip_frame(alpha, beta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The heading and the two curving directions of the module docstring, ``(t, e_alpha, e_beta)``, each of the
    angles' shape plus a last axis of 3."""
    sa, ca, sb, cb = np.sin(alpha), np.cos(alpha), np.sin(beta), np.cos(beta)
    zero = np.zeros_like(sa)
    t = np.stack([sb, -cb * sa, cb * ca], axis=-1)
    e_alpha = np.stack([zero, -ca, -sa], axis=-1)
    e_beta = np.stack([cb, sb * sa, -sb * ca], axis=-1)
    return t, e_alpha, e_beta


def heading_cosine(alpha, beta):
    """The cosine of the angle between the heading and the insertion axis +z: ``cos beta cos alpha``."""
    return np.cos(beta) * np.cos(alpha)


def bevel_angle(n, e_alpha, e_beta):
    """The bevel angle ``gamma`` whose curving direction ``n(gamma)`` is the unit vector ``n`` ``(..., 3)`` (in the
    plane of ``e_alpha, e_beta``): ``atan2(dot(n, e_beta), dot(n, e_alpha))``."""
    return np.arctan2(np.sum(n * e_beta, axis=-1), np.sum(n * e_alpha, axis=-1))


def arc_to(p, t, g, eps: float = 1e-12):
    """The circular arc that leaves ``p`` along the unit heading ``t`` and passes through ``g`` (each ``(..., 3)``).

    Returns ``(kappa, n, length, t_end)``: its curvature ``2 |d_perp| / |d|^2`` (1/mm; ``d = g - p``, ``d_perp``
    the part of ``d`` normal to ``t``), the unit normal ``n`` it curves toward (``t``-normal; any unit normal when
    ``g`` lies ahead on the line), its length to ``g`` (``theta / kappa`` with the turned angle ``theta = 2 atan2(
    |d_perp|, d . t)``; ``|d|`` on a straight line) and the heading at ``g``, ``cos theta t + sin theta n``. A point
    behind the tip (``d . t <= 0``) needs a turn of more than 180 deg: its length is still the arc's.
    """
    d = g - p
    par = np.sum(d * t, axis=-1)
    perp = d - par[..., None] * t
    h = np.linalg.norm(perp, axis=-1)
    dist2 = np.sum(d * d, axis=-1)
    kappa = 2.0 * h / np.maximum(dist2, eps)
    fallback, _ = normal_basis(t)  # a normal when g is on the line: any unit vector normal to t
    n = np.where((h > eps)[..., None], perp / np.maximum(h, eps)[..., None], fallback)
    theta = 2.0 * np.arctan2(h, par)
    length = np.where(kappa > eps, theta / np.maximum(kappa, eps), np.sqrt(dist2))
    t_end = np.cos(theta)[..., None] * t + np.sin(theta)[..., None] * n
    return kappa, n, length, t_end


def arc_points(p, t, n, kappa, s):
    """Points at arc lengths ``s`` ``(..., m)`` along the arc from ``p`` with heading ``t``, curving toward ``n``
    with curvature ``kappa`` ``(...)``: ``p + sin(k s)/k t + (1 - cos(k s))/k n`` (the straight line at ``k = 0``),
    shape ``(..., m, 3)``."""
    k = np.asarray(kappa)[..., None]
    ks = k * s
    small = np.abs(ks) < 1e-6
    ksafe = np.where(small, 1.0, k)
    along = np.where(small, s * (1.0 - ks * ks / 6.0), np.sin(ks) / ksafe)
    side = np.where(small, 0.5 * s * ks, (1.0 - np.cos(ks)) / ksafe)
    return p[..., None, :] + along[..., None] * t[..., None, :] + side[..., None] * n[..., None, :]


def normal_basis(c):
    """Two unit vectors ``(..., 3)`` normal to the unit vectors ``c`` and to each other: ``e1 = c x r / |c x r|``
    (``r`` the x axis, or the y axis where ``c`` is within 26 deg of x) and ``e2 = c x e1``."""
    ref = np.where(np.abs(c[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    e1 = np.cross(c, ref)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    return e1, np.cross(c, e1)


def polyline_clear(points, spheres, margin: float = 0.0):
    """``(N, ...)`` bools: the polyline through ``points`` ``(N, ..., S, 3)`` keeps out of every sphere ``(N, K, 4)``
    (``[centre, radius]``, radius 0: an unused slot) inflated by ``margin``: each segment's closest point to each
    centre lies at least ``radius + margin`` away. A segment ``p0 -> p1`` is the polyline of two points."""
    extra = points.ndim - 3
    obs = spheres.reshape(spheres.shape[:1] + (1,) * extra + (1,) + spheres.shape[1:])  # (N, .., 1, K, 4)
    a, b = points[..., :-1, None, :], points[..., 1:, None, :]  # (N, .., S-1, 1, 3)
    seg = b - a
    w = obs[..., :3] - a
    s = np.clip(np.sum(w * seg, -1) / np.maximum(np.sum(seg * seg, -1), 1e-300), 0.0, 1.0)
    d2 = np.sum((a + s[..., None] * seg - obs[..., :3]) ** 2, axis=-1)
    r = obs[..., 3]
    inside = (r > 0) & (d2 < (r + margin) ** 2)
    return ~np.any(inside, axis=(-2, -1))
