"""Drawing the needle path as an RGB image with NumPy only (no display, no extra dependency)."""

from __future__ import annotations

import numpy as np

__all__ = ["render_path"]

_BG = (255, 255, 255)
_AXIS = (170, 170, 170)
_TARGET = (40, 160, 60)
_PATH = (30, 80, 200)
_TIP = (220, 30, 30)
_LIMIT = (240, 200, 200)


def _polyline(img, px, py, color, width=1):
    h, w, _ = img.shape
    if len(px) == 0:
        return
    if len(px) > 1:
        seg = max(1, int(np.max(np.hypot(np.diff(px), np.diff(py)))) + 1)
        t = np.linspace(0.0, 1.0, seg, endpoint=False)
        xs = (px[:-1, None] + np.diff(px)[:, None] * t).ravel()
        ys = (py[:-1, None] + np.diff(py)[:, None] * t).ravel()
        xs, ys = np.append(xs, px[-1]), np.append(ys, py[-1])
    else:
        xs, ys = px, py
    for dx in range(-(width // 2), width - width // 2):
        for dy in range(-(width // 2), width - width // 2):
            xi = np.clip(np.round(xs).astype(int) + dx, 0, w - 1)
            yi = np.clip(np.round(ys).astype(int) + dy, 0, h - 1)
            img[yi, xi] = color


def render_path(depth, x, ref_depth, ref_x, *, length: float, x_limit: float, size=(300, 600)) -> np.ndarray:
    """An ``(H, W, 3)`` uint8 image: insertion depth (mm) to the right, tip offset x (mm) upward.

    Draws the safe band |x| <= x_limit (pink edges), the axis x = 0, the target path (green), the needle path
    (blue) and the current tip (red square).
    """
    h, w = size
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[:] = _BG
    xr = 1.1 * x_limit
    margin = 10

    def to_px(d, v):
        d, v = np.asarray(d, float), np.asarray(v, float)
        return margin + d / length * (w - 2 * margin), (h - 1) / 2 - v / xr * ((h - 1) / 2 - margin)

    for v in (-x_limit, x_limit):
        _polyline(img, *to_px([0, length], [v, v]), _LIMIT)
    _polyline(img, *to_px([0, length], [0, 0]), _AXIS)
    if len(ref_depth):
        _polyline(img, *to_px(ref_depth, ref_x), _TARGET, width=2)
    if len(depth):
        px, py = to_px(depth, x)
        _polyline(img, px, py, _PATH, width=2)
        _polyline(img, px[-1:], py[-1:], _TIP, width=7)
    return img
