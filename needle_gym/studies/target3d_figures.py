"""Figures of the 3-D study: tip paths past the obstacles, and success against the curvature mismatch."""

from __future__ import annotations

import numpy as np

from needle_gym.studies.figures import pyplot, save_png

__all__ = ["paths_figure", "mismatch_figure"]


def _sphere(ax, c, r, color):
    u, v = np.mgrid[0:2 * np.pi:16j, 0:np.pi:9j]
    ax.plot_surface(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v), c[2] + r * np.cos(v),
                    color=color, alpha=0.35, linewidth=0)


def paths_figure(path: str, rows: dict) -> str:
    """One 3-D panel per row (``{name: [{"path", "target", "obstacles", "success"}, ...]}``): the runs' tip paths
    (green: success, red: not), their targets and obstacles (run 0's drawn)."""
    plt = pyplot()
    fig = plt.figure(figsize=(4.2 * max(len(rows), 1), 4.4))
    for j, (name, runs) in enumerate(rows.items()):
        ax = fig.add_subplot(1, max(len(rows), 1), j + 1, projection="3d")
        for k, run in enumerate(runs):
            p = run["path"]
            ax.plot(p[:, 0], p[:, 1], p[:, 2], color="g" if run["success"] else "r", lw=1.0)
            if k == 0:
                for o in run["obstacles"]:
                    if o[3] > 0:
                        _sphere(ax, o[:3], o[3], "0.4")
                _sphere(ax, run["target"], 1.5, "b")
        ax.set(xlabel="x (mm)", ylabel="y (mm)", zlabel="depth z (mm)", title=name)
        ax.title.set_fontsize(8)
    return save_png(fig, path)


def mismatch_figure(path: str, table: list[dict]) -> str:
    """Success rate against the curvature ratio k'/k on ``obstacles``, one line per swept controller (the ratio-1
    point is the scenario's own +/-5 % model)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    by_row: dict = {}
    for r in table:
        if r["scenario"] != "obstacles":
            continue
        ratio = 1.0 if r["curvature_ratio"] == "model" else float(r["curvature_ratio"])
        by_row.setdefault(r["controller"], []).append((ratio, r["success_rate"]))
    for name, pts in by_row.items():
        if len(pts) > 1:
            pts.sort()
            ax.plot(*zip(*pts), "o-", label=name)
    ax.set(xscale="log", xlabel="curvature ratio k'/k (log)", ylabel="success rate", ylim=(0, 1.02),
           title="obstacles: success against curvature mismatch")
    ax.legend(fontsize=7)
    return save_png(fig, path)
