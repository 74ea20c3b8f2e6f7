"""The MPC's default weights for its converged solver, IPOPT, tuned on validation seeds only
(``python -m needle_gym.studies.mpc_tuning``).

:data:`~needle_gym.controllers.mpc.MPC_DEFAULTS` were set for L-BFGS-B stopped at 30 iterations; IPOPT solves the
same problem to its optimum, and at those weights its plans are more aggressive (on ``breathing`` 14 of 30
validation runs ended at the bevel-angle limit; see the record). The grid :data:`GRID` varies the two weights that
set how hard a plan may turn: the soft bevel-angle bound ``gamma_max_deg`` and the effort weight ``r_u``; the other
weights, the horizon and the rate stay as they were.

Each candidate runs, fed the env's ASVD-UKF, on the first ``n_runs`` validation seeds
(:data:`~needle_gym.seeds.VALIDATION_SEEDS`) of every place the MPC is compared (:data:`PLACES`): the comparison
settings (:mod:`needle_gym.studies.settings`, each with its :data:`~needle_gym.studies.mpc_eval.SETTING_TUNING`)
and the closed-loop study's other scenarios. One default serves them all, so the rule is joint: the fewest
terminated runs summed over the places, then the lowest mean over the places of the candidate's RMSE over the
best candidate's RMSE there (a place where every candidate fails all its runs counts as 1 for all). The record
(:data:`RECORD`, JSON, and :data:`TABLE`) is written by :func:`run_mpc_tuning`; a test checks that its winner is
``MPC_DEFAULTS``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

__all__ = ["GRID", "PLACES", "RECORD", "TABLE", "candidates", "place_env", "evaluate_candidate", "rank",
           "run_mpc_tuning"]

_HERE = os.path.dirname(os.path.abspath(__file__))
RECORD = os.path.join(_HERE, "mpc_tuning.json")
TABLE = os.path.join(_HERE, "mpc_tuning.md")
#: the grid: soft bevel-angle bound (deg) x effort weight
GRID = dict(gamma_max_deg=(30.0, 45.0, 60.0), r_u=(1e-3, 1e-1, 10.0))
#: where the MPC is compared: the comparison settings, then the closed-loop study's scenarios that are none
PLACES = ("paper-table3", "wide-start", "x0 = -5 mm", "x0 = -6 mm", "u_max = 0.01", "outliers-dropouts",
          "breathing", "tissue-layers")
_VERSION = 1


def candidates() -> dict:
    """``{label: MPC keyword arguments}`` of the grid, every one with ``solver="ipopt"``."""
    return {f"gamma_max {g:g} deg, r_u {r:g}": dict(solver="ipopt", gamma_max_deg=g, r_u=r)
            for g in GRID["gamma_max_deg"] for r in GRID["r_u"]}


def place_env(place: str) -> tuple[float, dict, dict]:
    """``(u_max, env keyword arguments, the setting's MPC departures)`` of a place of :data:`PLACES`."""
    from needle_gym.controllers import DEFAULT_U_MAX
    from needle_gym.studies.mpc_eval import SETTING_TUNING
    from needle_gym.studies.settings import FILTER, SETTINGS

    if place in SETTINGS:
        st = SETTINGS[place]
        return st.u_max, st.env(), SETTING_TUNING.get(place, {})
    if place not in PLACES:
        raise ValueError(f"place must be one of {PLACES}, got place={place!r}")
    return DEFAULT_U_MAX, dict(scenario=place, obs_mode="estimate", filter=FILTER), {}


def evaluate_candidate(mpc_kwargs: dict, place: str, n_runs: int, seed: int) -> dict:
    """The MPC with ``mpc_kwargs`` on ``n_runs`` validation seeds from ``seed`` at ``place``:
    :func:`~needle_gym.studies.evaluate.evaluate_controller`'s metrics."""
    from needle_gym.controllers import MPC
    from needle_gym.studies.evaluate import evaluate_controller
    from needle_gym.studies.mpc_eval import check_validation_runs

    check_validation_runs(seed, n_runs)
    u_max, env, departures = place_env(place)
    return evaluate_controller(MPC(u_max=u_max, **{**departures, **mpc_kwargs}), n_runs=n_runs, seed=seed, **env)


def rank(scores: dict) -> list[dict]:
    """Rows ``{label, terminated, relative_rmse, <place>: rmse}`` of ``scores`` (``{label: {place: metrics}}``,
    each with ``rmse_mm``, ``terminated`` and ``n_runs``), best first by the module docstring's rule."""
    places = list(next(iter(scores.values())))
    best = {p: min(s[p]["rmse_mm"] for s in scores.values()) for p in places}
    lost = {p for p in places if all(s[p]["terminated"] == s[p]["n_runs"] for s in scores.values())}
    rows = []
    for label, s in scores.items():
        rel = [1.0 if p in lost or best[p] <= 0 else s[p]["rmse_mm"] / best[p] for p in places]
        rows.append(dict(label=label, terminated=sum(s[p]["terminated"] for p in places),
                         relative_rmse=sum(rel) / len(rel), **{p: s[p]["rmse_mm"] for p in places}))
    return sorted(rows, key=lambda r: (r["terminated"], r["relative_rmse"]))


def run_mpc_tuning(n_runs: int = 30, seed: int | None = None, out_dir: str = os.path.join("results", "mpc_tuning"),
                   labels=None, record: str | None = RECORD, table: str = TABLE, executor=None,
                   ray_address: str | None = None, progress: bool = False) -> list[dict]:
    """Evaluate every candidate (or those of ``labels``) at every place (cells kept in ``out_dir``: a run
    resumes), then, with the whole grid in, write the ranking to ``record`` and ``table``; returns it."""
    from needle_gym.seeds import VALIDATION_SEEDS
    from needle_gym.studies.executor import Cell, Job, resolve_executor, run_cells
    from needle_gym.studies.store import CellStore, atomic_write, git_commit, markdown_table, provenance

    seed = VALIDATION_SEEDS.start if seed is None else seed
    grid = candidates()
    bad = [x for x in (labels or ()) if x not in grid]
    if bad:
        raise ValueError(f"labels must be among {list(grid)}, got {bad}")
    chosen = {k: grid[k] for k in (labels or grid)}
    cells = [Cell(dict(study="mpc_tuning", v=_VERSION, candidate=kw, place=p, n_runs=n_runs, seed=seed),
                  Job(evaluate_candidate, (kw, p, n_runs, seed))) for kw in chosen.values() for p in PLACES]
    ex, owned = resolve_executor(executor, ray_address)
    try:
        results, _ = run_cells(CellStore(out_dir), cells, ex, progress=progress)
    finally:
        if owned:
            ex.close()
    if labels is not None and len(chosen) < len(grid):
        return []
    scores = {label: {p: results[i * len(PLACES) + j] for j, p in enumerate(PLACES)}
              for i, label in enumerate(chosen)}
    rows = rank(scores)
    if record is not None:
        head = provenance()  # before the record is written (which makes the tree differ from its commit)
        winner = grid[rows[0]["label"]]
        atomic_write(record, json.dumps(dict(n_runs=n_runs, seeds=[seed, seed + n_runs - 1], places=list(PLACES),
                                             winner=winner, ranking=rows, commit=git_commit(),
                                             scores={label: {p: {k: m[k] for k in ("rmse_mm", "terminated", "n_runs")}
                                                             for p, m in sc.items()} for label, sc in scores.items()}),
                                        indent=1) + "\n")
        heads = ["candidate (IPOPT)", "terminated (sum)", "mean RMSE / best", *(f"{p} RMSE (mm)" for p in PLACES)]
        what = (f"MPC weights for IPOPT (validation seeds {seed}..{seed + n_runs - 1}, {n_runs} runs per place, fed "
                "the env's asvd-ukf; written by `python -m needle_gym.studies.mpc_tuning`; best first)\n\n")
        atomic_write(table, head + what + markdown_table(rows, ["label", "terminated", "relative_rmse", *PLACES],
                                                        heads, digits=4))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m needle_gym.studies.mpc_tuning", description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=30, help="validation runs per candidate and place")
    p.add_argument("--out", default=os.path.join("results", "mpc_tuning"), help="the cells' folder (resumes)")
    p.add_argument("--only", action="append", help="evaluate this candidate's cells only (repeatable)")
    p.add_argument("--ray", default=None, help="a Ray cluster's address (the distributed extra)")
    a = p.parse_args(argv)
    if a.runs < 2:
        p.error(f"--runs must be at least 2, got {a.runs}")
    rows = run_mpc_tuning(a.runs, out_dir=a.out, labels=a.only, ray_address=a.ray, progress=True)
    for r in rows:
        print(f"{r['label']:32s} terminated {r['terminated']:3d}  mean RMSE / best {r['relative_rmse']:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
