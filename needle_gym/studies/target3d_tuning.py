"""Tuning of the 3-D study's controllers on validation seeds: ``python -m needle_gym.studies.target3d_tuning NAME``.

Four tunings (:data:`TARGETS`), each of one controller's few settings, in this order (each later one runs with the
settings the earlier ones chose, now the defaults):

``law``
    the aim-and-spin law (:class:`~needle_gym.controllers.aim_and_spin.AimAndSpin`: ``lookahead``, ``gain``,
    ``k_gamma``), the inner loop of every steering row, on its own row (obstacle-blind) over the scenarios without
    obstacles (``open``, ``tissue-layers``, ``outliers-dropouts``), where it is the whole controller;
``arc``
    the arc planner (:class:`~needle_gym.controllers.aim_and_spin.ArcPlanner`), on its row with the curvature
    state, over ``obstacles`` and ``curvature-unknown``;
``rrt``
    the RRT (:class:`~needle_gym.controllers.rrt3d.RRTPlanner`), on its row, over the same two scenarios;
``mpc``
    the MPC (:class:`~needle_gym.controllers.mpc3d.TargetMPC`: ``replan_every``, ``margin``, ``r_w``), on its row,
    over the same two scenarios, on fewer runs (1-2 s of IPOPT per run).

The RRT and the MPC run on fewer validation runs than the law and the arc planner (100 and 60 per scenario, against
250): their candidates cost 10-50 times more per run.

Each is a coordinate search: from the starting values (the values written by hand before any tuning), each setting
in turn takes every value of its grid with the others at the best so far, and keeps the best (the incumbent on a
tie). One setting for all of a tuning's scenarios at once (a user does not know their scenario): each candidate
runs the row (:func:`needle_gym.studies.target3d.run_cell`) on the same ``n_runs`` validation seeds of each
scenario, from 5000 (:data:`needle_gym.seeds.VALIDATION_SEEDS`); the test seeds (0-4999) are never run here
(checked). Objective (:func:`objective`), in this order: the pooled success rate (higher), obstacle hits (fewer),
the mean targeting error (smaller) rounded to the tuning's resolution (``err_digits`` decimals of a mm: finer
differences do not tell settings apart over these runs; rounding, not a tolerance, so two errors closer than that
can still round apart), the controller's time per decision (smaller: of equally good settings
the cheapest; to ``ms_digits`` decimals, or exact).

Writes the tuning's record (:func:`record_path`: ``tuning3d/NAME.json``, package data): the chosen values, their
validation figures per scenario and every evaluation, the defaults of the row's controllers it ran with (the
law's too: a later tuning runs with the earlier ones' choices), the commit and whether the tree had uncommitted
changes (the records before these two fields cannot show which law values they ran with). The controllers'
defaults equal each record's ``chosen``
(tested).
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from dataclasses import dataclass, field

from needle_gym.seeds import VALIDATION_SEEDS, check_disjoint

__all__ = ["Tuning", "TARGETS", "tune", "objective", "load_record", "record_path"]

_HERE = os.path.dirname(os.path.abspath(__file__))
_NO_OBSTACLES = ("open", "tissue-layers", "outliers-dropouts")
_OBSTACLES = ("obstacles", "curvature-unknown")


@dataclass(frozen=True)
class Tuning:
    """One tuning (module docstring): the study's ``row``, the ``scenarios`` it is tuned over at once, the ``grid``
    each setting may take (visited in this order), the ``start``, which options of
    :func:`~needle_gym.studies.target3d.run_cell` the settings are (``"planner"``, ``"law"`` or ``"mpc"``), the
    validation runs per scenario and candidate, and the objective's resolutions."""

    row: str
    scenarios: tuple[str, ...]
    grid: dict = field(hash=False)
    start: dict = field(hash=False)
    options: str
    n_runs: int = 250
    err_digits: int = 2
    ms_digits: int | None = None


TARGETS: dict[str, Tuning] = {
    "law": Tuning("aim-and-spin, obstacle-blind", _NO_OBSTACLES,
                  {"lookahead": (0.0, 1.0, 3.0, 10.0), "gain": (1.0, 1.2, 1.5), "k_gamma": (2.0, 4.0, 8.0)},
                  {"lookahead": 1.0, "gain": 1.2, "k_gamma": 4.0}, "law", err_digits=3, ms_digits=2),
    "arc": Tuning("aim-and-spin + arc planner, curvature state", _OBSTACLES,
                  {"replan_every": (5, 10, 20), "margin": (0.3, 0.5, 1.0), "kappa_frac": (0.8, 0.9, 1.0),
                   "angles": (8, 16, 32)},
                  {"replan_every": 10, "margin": 0.5, "kappa_frac": 0.9, "angles": 16}, "planner", err_digits=3),
    "rrt": Tuning("aim-and-spin + RRT, curvature state", _OBSTACLES,
                  {"replan_every": (5, 10, 20), "step": (5.0, 10.0, 20.0), "goal_bias": (0.05, 0.2, 0.5),
                   "iterations": (100, 200, 400), "margin": (0.3, 0.5, 1.0)},
                  {"replan_every": 10, "step": 10.0, "goal_bias": 0.2, "iterations": 200, "margin": 0.5}, "planner",
                  n_runs=100),
    "mpc": Tuning("MPC (IPOPT), obstacles as constraints, curvature state", _OBSTACLES,
                  {"replan_every": (10, 20, 40), "margin": (0.3, 0.5, 1.0), "r_w": (1.0, 10.0, 100.0)},
                  {"replan_every": 20, "margin": 0.5, "r_w": 10.0}, "mpc", n_runs=60, ms_digits=1),
}


def record_path(name: str) -> str:
    """The packaged record of the tuning ``name``."""
    if name not in TARGETS:
        raise ValueError(f"no 3-D tuning named {name!r}: the tunings are {sorted(TARGETS)}")
    return os.path.join(_HERE, "tuning3d", f"{name}.json")


def objective(per_scenario: dict, err_digits: int = 2, ms_digits: int | None = None) -> tuple:
    """The sort key of a candidate's ``{scenario: metrics}`` (module docstring): smaller is better."""
    runs = sum(m["runs"] for m in per_scenario.values())
    success = sum(m["success_rate"] * m["runs"] for m in per_scenario.values()) / runs
    hits = sum(m["obstacle_hits"] for m in per_scenario.values())
    err = sum(m["targeting_error_mean_mm"] for m in per_scenario.values()) / len(per_scenario)
    ms = sum(m["decision_ms"] for m in per_scenario.values()) / len(per_scenario)
    return (-round(success, 6), hits, round(err, err_digits), ms if ms_digits is None else round(ms, ms_digits))


def _evaluate(t: Tuning, options: dict, n_runs: int, seed: int) -> dict:
    from needle_gym.studies.target3d import run_cell

    kw = {f"{t.options}_options": options}
    return {sc: run_cell(t.row, sc, "model", n_runs, seed, **kw)[0] for sc in t.scenarios}


def _git(*args) -> str | None:
    try:
        return subprocess.run(["git", *args], cwd=_HERE, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def _commit() -> tuple[str | None, bool | None]:
    """The checkout's commit and whether its tree had uncommitted changes (None: not a git checkout)."""
    head = _git("rev-parse", "HEAD") or None
    status = _git("status", "--porcelain", "--untracked-files=no") if head else None
    return head, None if status is None else bool(status)


def tune(name: str = "rrt", n_runs: int | None = None, seed: int = VALIDATION_SEEDS.start, path: str | None = "",
         log=print) -> dict:
    """Run the tuning ``name`` (:data:`TARGETS`) on validation seeds ``seed .. seed + n_runs - 1`` of each of its
    scenarios (``n_runs``: None for the tuning's own) and write its record to ``path`` (``""``: the packaged one,
    :func:`record_path`; None: not written, nor half-written: the file is replaced whole); returns the record."""
    from needle_gym.studies.store import atomic_write

    if name not in TARGETS:
        raise ValueError(f"no 3-D tuning named {name!r}: the tunings are {sorted(TARGETS)}")
    t = TARGETS[name]
    if n_runs is not None and (isinstance(n_runs, bool) or int(n_runs) != n_runs or n_runs < 1):
        raise ValueError(f"n_runs must be None (the tuning's own) or an integer >= 1, got n_runs={n_runs!r}")
    n_runs = t.n_runs if n_runs is None else int(n_runs)
    seeds = range(seed, seed + n_runs)
    check_disjoint(f"the {name} tuning", seeds)
    if seeds.start not in VALIDATION_SEEDS or seeds[-1] not in VALIDATION_SEEDS:
        raise ValueError(f"the tuning runs on validation seeds {VALIDATION_SEEDS.start}..{VALIDATION_SEEDS.stop - 1},"
                         f" got seeds {seeds.start}..{seeds[-1]}")
    from needle_gym.studies.target3d import ROWS, controller_settings

    commit, dirty = _commit()
    t0 = time.perf_counter()
    best = dict(t.start)
    done: dict = {}

    def score(opts):
        key = json.dumps(opts, sort_keys=True)
        if key not in done:
            done[key] = _evaluate(t, opts, n_runs, seed)
            log(f"  {key}: " + "; ".join(f"{sc} success {m['success_rate']:.3f} hits {m['obstacle_hits']} error "
                                         f"{m['targeting_error_mean_mm']:.4f} mm {m['decision_ms']:.3f} ms"
                                         for sc, m in done[key].items()))
        return objective(done[key], t.err_digits, t.ms_digits)

    for setting, values in t.grid.items():
        incumbent = score(best)
        scored = [(score(dict(best, **{setting: v})), v) for v in values]
        top = min(s for s, _ in scored)
        if top < incumbent:
            best[setting] = next(v for s, v in scored if s == top)
    record = dict(
        objective="pooled success rate (higher), obstacle hits (fewer), mean targeting error to "
                  f"{10.0 ** -t.err_digits:g} mm (smaller), ms per decision "
                  f"{'exact' if t.ms_digits is None else f'to {10.0 ** -t.ms_digits:g} ms'} (smaller), over the "
                  "scenarios together; the incumbent kept on a tie",
        tuning=name, row=t.row, options=t.options, scenarios=list(t.scenarios),
        filter="robust-ukf" + (" with the curvature state" if "curvature state" in t.row else ""),
        seeds=f"validation seeds {seed}..{seed + n_runs - 1} of each scenario (no test seed used)",
        search="coordinate search from 'start' over 'grid', the settings in the grid's order",
        start=t.start, grid={k: list(v) for k, v in t.grid.items()}, chosen=best,
        validation=done[json.dumps(best, sort_keys=True)],
        evaluations=[dict(settings=json.loads(k), **v) for k, v in done.items()],
        defaults=controller_settings(ROWS[t.row]),
        seconds=round(time.perf_counter() - t0, 1), git_commit=commit, uncommitted_changes=dirty)
    if path is not None:
        atomic_write(path or record_path(name), json.dumps(record, indent=1) + "\n")
    return record


def load_record(name: str = "rrt") -> dict:
    """The packaged record of the tuning ``name``."""
    with open(record_path(name)) as f:
        return json.load(f)


if __name__ == "__main__":  # pragma: no cover - the tuning run itself
    import argparse

    p = argparse.ArgumentParser(description="tune one of the 3-D study's controllers on validation seeds")
    p.add_argument("name", choices=sorted(TARGETS), help="the tuning (module docstring)")
    p.add_argument("--runs", type=int, default=None, help="validation runs per scenario and candidate")
    p.add_argument("--out", default="", help="the record to write (default: the packaged one)")
    a = p.parse_args()
    r = tune(a.name, a.runs, path=a.out)
    print("chosen:", r["chosen"])
