"""Figures of the studies (matplotlib, Agg backend: no display needed). Each function writes one PNG."""

from __future__ import annotations

import io
import os

import numpy as np

from needle_gym.studies.store import atomic_write

__all__ = ["estimate_figure", "error_figure", "states_figure", "tracking_vs_depth_figure", "path_3d_figure",
           "consistency_figure", "pyplot", "save_png"]


def pyplot():
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: str) -> str:
    """``fig`` as a PNG at ``path`` (written atomically), then closed; returns ``path``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    pyplot().close(fig)
    atomic_write(path, buf.getvalue())
    return path


def estimate_figure(path, t, curves: dict, title: str, run: int = 0) -> str:
    """``curves = {name: (estimate, truth)}`` of x, each ``(runs, steps)``. Left: one run's true x (solid) and
    estimates (dashed); right: each estimate's RMS error over runs against time."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    ax = axes[0]
    for i, (name, (est, truth)) in enumerate(curves.items()):
        line = ax.plot(t, truth[run], "-", lw=1.0, alpha=0.6, label=f"true x ({name})" if i == 0 else None)
        ax.plot(t, est[run], "--", lw=1.0, color=line[0].get_color() if i else None, label=name)
    ax.set(xlabel="t (s)", ylabel="x (mm)", title=f"{title}: run {run}")
    ax.legend(fontsize=8)
    ax = axes[1]
    for name, (est, truth) in curves.items():
        ax.plot(t, np.sqrt(np.mean((est - truth) ** 2, axis=0)), lw=1.0, label=name)
    ax.set(xlabel="t (s)", ylabel="RMS error of x over runs (mm)", yscale="log", title="all runs")
    ax.legend(fontsize=8)
    return save_png(fig, path)


def states_figure(path, t, truth3, est3, title: str, run: int = 0) -> str:
    """The three states of one run: truth and estimate (the paper's Figs. 4-6)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    labels = ["x (mm)", "beta (deg)", "gamma (deg)"]
    scale = [1.0, 180 / np.pi, 180 / np.pi]
    for i, ax in enumerate(axes):
        ax.plot(t, truth3[run, :, i] * scale[i], "k-", lw=1.2, label="true")
        ax.plot(t, est3[run, :, i] * scale[i], "r--", lw=1.0, label="estimate")
        ax.set(xlabel="t (s)", ylabel=labels[i])
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    return save_png(fig, path)


def error_figure(path, t, errors: dict, title: str, run: int = 0) -> str:
    """Estimation error of x against time for several filters (the paper's Fig. 7): one run and mean |e|."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for name, e in errors.items():
        axes[0].plot(t, e[run], lw=0.9, label=name)
        axes[1].plot(t, np.mean(np.abs(e), axis=0), lw=1.0, label=name)
    axes[0].set(xlabel="t (s)", ylabel="x_hat - x (mm)", title=f"{title}: run {run}")
    axes[1].set(xlabel="t (s)", ylabel="mean |error| (mm)", yscale="log", title="mean over all runs")
    axes[0].legend(fontsize=8)
    return save_png(fig, path)


def tracking_vs_depth_figure(path, depth_grid, curves: dict, title: str) -> str:
    """RMS tracking error over runs against insertion depth, one line per row of the closed-loop study."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    colors = plt.get_cmap("tab20").colors  # one colour per row (up to 20), the legend beside the axes
    for i, (name, e) in enumerate(curves.items()):
        ax.plot(depth_grid, e, lw=1.1, label=name, color=colors[(2 * i) % 20 + (2 * i) // 20 % 2])
    ax.set(xlabel="insertion depth z (mm)", ylabel="RMS of x - x_ref over runs (mm)", yscale="log", title=title)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return save_png(fig, path)


def path_3d_figure(path, paths: dict, title: str) -> str:
    """3-D needle paths ``{name: (x, y, z)}`` (mm), insertion depth z along the first axis."""
    plt = pyplot()
    fig = plt.figure(figsize=(7, 5))
    ax = fig.add_subplot(projection="3d")
    for name, (x, y, z) in paths.items():
        ax.plot(z, y, x, lw=1.2, label=name)
    ax.set(xlabel="depth z (mm)", ylabel="y (mm)", zlabel="x (mm)", title=title)
    ax.legend(fontsize=8)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    return save_png(fig, path)


def consistency_figure(path, t, nees: dict, title: str) -> str:
    """The N-run average NEES against time, ``nees = {name: (per-run NEES (N, T+1), dof n)}``, each with its
    chi-square 95 % band (:func:`~needle_gym.studies.consistency.chi2_band`, dashed) and the consistent
    value n (dotted)."""
    from needle_gym.studies.consistency import BURN_IN, chi2_band, run_average

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    bands = {}
    for name, (values, dof) in nees.items():
        mean, count = run_average(values)
        line = ax.plot(t[1:], mean[1:], lw=1.0, label=name)[0]
        key = (dof, int(count[1:].max(initial=0)))
        if key not in bands:
            lo, hi = chi2_band(count[1:], dof)
            bands[key] = ax.fill_between(t[1:], lo, hi, color=line.get_color(), alpha=0.12, lw=0)
            ax.axhline(dof, color="k", ls=":", lw=0.8)
    ax.axvline(BURN_IN, color="grey", ls="--", lw=0.8)
    ax.set(xlabel="t (s)", ylabel="N-run average NEES", yscale="log",
           title=title + " (shaded: 95 % band; dashed: burn-in)")
    ax.legend(fontsize=8)
    return save_png(fig, path)
