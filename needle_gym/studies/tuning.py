"""Tuning of feedback linearisation's gains per comparison setting, on validation seeds only (``needle-gym tune``).

Objective: the pooled tracking RMSE (mm) of :func:`~needle_gym.studies.evaluate.evaluate_controller` (a terminated run
is charged ``x_limit`` for its remaining periods) over the first ``n_runs`` of
:data:`~needle_gym.seeds.VALIDATION_SEEDS` (5000..), every controller fed the setting's estimate (the env's
ASVD-UKF, :mod:`needle_gym.studies.settings`). The same seeds for every candidate (common random numbers), so
the objective is a deterministic function of the gains. No test seed is ever evaluated here (checked before
each evaluation, :func:`validation_seeds`).

Families searched per setting (gains of the outer loop on eq. 14, :func:`needle_gym.controllers.outer_loop_gain`):

* ``triple_pole``: ``(p, p, p)``, ``p`` in :data:`POLE_BOUNDS` (``control.acker``): a log grid, then
  ``scipy.optimize.minimize_scalar`` (bounded) between the grid neighbours of the best point;
* ``distinct_poles``: three real poles (``control.place``), Nelder-Mead (scipy) on ``log|p_i|`` from the
  triple-pole optimum spread by x0.8 / x1.25, at most :data:`NM_MAXFEV` evaluations;
* ``bounded``: :class:`needle_gym.controllers.BoundedFeedbackLinearization` with a triple pole: ``rho`` on
  :data:`RHO_GRID` at the tuned triple pole, then the pole by the bounded 1-D search at the best ``rho``.

The tuned FL (``kind="fl"``) is the better of the two FL families on the objective. The record
(:data:`RECORD`, JSON, with the seeds, the objective values, the number of evaluations and the git commit) and
its Markdown table (:data:`TABLE`) are written by :func:`run_tuning`; :func:`tuned_controller` reads it.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np

from needle_gym.seeds import TEST_SEEDS, VALIDATION_SEEDS, check_disjoint
from needle_gym.studies.evaluate import evaluate_controller
from needle_gym.studies.settings import FILTER, get_setting, list_settings
from needle_gym.studies.store import atomic_write, git_commit, markdown_table

__all__ = ["RECORD", "TABLE", "POLE_BOUNDS", "RHO_GRID", "validation_seeds", "search_pole", "search_poles",
           "tune_setting", "run_tuning", "load_record", "tuned_controller", "setting_for_scenario",
           "merge_records"]

_HERE = os.path.dirname(os.path.abspath(__file__))
RECORD = os.path.join(_HERE, "tuned_gains.json")
TABLE = os.path.join(_HERE, "tuned_gains.md")
#: bounds of the magnitude of a triple pole, 1/s (the default is 0.1)
POLE_BOUNDS = (0.02, 0.4)
#: points of the log grid before the 1-D refinement
GRID_POINTS = 5
#: bounded FL: the fractions rho of the curvature limit tried
RHO_GRID = (0.5, 0.7, 0.9)
NM_MAXFEV = 12
_evaluate = evaluate_controller  # the evaluation, a module attribute so that tests can watch the seeds it gets


def validation_seeds(n_runs: int) -> range:
    """The first ``n_runs`` validation seeds; ``ValueError`` for more than there are, or if they touch a test seed."""
    if isinstance(n_runs, bool) or not isinstance(n_runs, int) or not 2 <= n_runs <= len(VALIDATION_SEEDS):
        raise ValueError(f"n_runs must be an int in 2..{len(VALIDATION_SEEDS)} (the validation seeds), "
                         f"got n_runs={n_runs!r}")
    seeds = range(VALIDATION_SEEDS.start, VALIDATION_SEEDS.start + n_runs)
    check_disjoint("tuning", seeds, TEST_SEEDS)
    return seeds


def _objective(setting, n_runs: int, make) -> float:
    """Tracking RMSE (mm) of ``make(u_max)`` on the setting over the validation seeds (inf if it cannot be built)."""
    seeds = validation_seeds(n_runs)
    try:
        ctrl = make(setting.u_max)
    except ValueError:  # e.g. a design python-control cannot place
        return math.inf
    r = _evaluate(ctrl, n_runs=len(seeds), seed=seeds.start, **setting.env())
    check_disjoint("tuning", range(r.get("seed", seeds.start), r.get("seed", seeds.start) + len(seeds)))
    return float(r["rmse_mm"])


def search_pole(f, bounds=POLE_BOUNDS, grid: int = GRID_POINTS, xatol: float = 0.03) -> dict:
    """Minimise ``f(p)`` over the pole magnitude ``p`` in ``bounds``: a log grid of ``grid`` points, then
    ``minimize_scalar(method="bounded")`` on ``log p`` between the best point's neighbours (``xatol`` in log p).
    Returns ``{"p", "value", "evaluations"}``; every value of ``f`` is computed once."""
    from scipy.optimize import minimize_scalar

    cache: dict[float, float] = {}

    def g(logp: float) -> float:
        key = round(float(logp), 12)
        if key not in cache:
            cache[key] = float(f(math.exp(key)))
        return cache[key]

    lo, hi = math.log(bounds[0]), math.log(bounds[1])
    xs = np.linspace(lo, hi, grid)
    vals = [g(x) for x in xs]
    i = int(np.argmin(vals))
    a, b = xs[max(i - 1, 0)], xs[min(i + 1, grid - 1)]
    minimize_scalar(g, bounds=(a, b), method="bounded", options={"xatol": xatol})
    best = min(cache, key=cache.get)
    return {"p": math.exp(best), "value": cache[best], "evaluations": len(cache)}


def search_poles(f, start, maxfev: int = NM_MAXFEV) -> dict:
    """Minimise ``f(poles)`` over three real poles ``-exp(theta)`` by Nelder-Mead on ``theta`` from the magnitudes
    ``start``. Returns ``{"poles", "value", "evaluations"}`` (the best point evaluated)."""
    from scipy.optimize import minimize

    seen: dict[tuple, float] = {}

    def g(theta) -> float:
        key = tuple(sorted(round(float(x), 12) for x in theta))
        if key not in seen:
            seen[key] = float(f(tuple(-math.exp(x) for x in key)))
        return seen[key]

    minimize(g, np.log(np.asarray(start, dtype=float)), method="Nelder-Mead",
             options={"maxfev": maxfev, "xatol": 0.01, "fatol": 1e-4})
    best = min(seen, key=seen.get)
    return {"poles": [-math.exp(x) for x in best], "value": seen[best], "evaluations": len(seen)}


def tune_setting(name: str, n_runs: int = 200, log=print) -> dict:
    """Tune every family on the setting ``name``; the record entry of that setting."""
    from needle_gym.controllers import BoundedFeedbackLinearization, FeedbackLinearization

    setting = get_setting(name)
    t0 = time.perf_counter()

    def fl(poles):
        return lambda u_max: FeedbackLinearization(poles=poles, u_max=u_max)

    def obj(make):
        return _objective(setting, n_runs, make)

    out = {"n_runs": n_runs, "default": {"poles": [-0.1] * 3, "rmse_mm": obj(fl((-0.1,) * 3))}}
    tp = search_pole(lambda p: obj(fl((-p,) * 3)))
    out["triple_pole"] = {"poles": [-tp["p"]] * 3, "rmse_mm": tp["value"], "evaluations": tp["evaluations"]}
    log(f"  {name}: default {out['default']['rmse_mm']:.4f} mm, triple pole -{tp['p']:.4g}: {tp['value']:.4f} mm")
    dp = search_poles(lambda poles: obj(fl(poles)), (tp["p"] * 0.8, tp["p"], tp["p"] * 1.25))
    out["distinct_poles"] = {"poles": dp["poles"], "rmse_mm": dp["value"], "evaluations": dp["evaluations"]}
    log(f"  {name}: distinct poles {np.round(dp['poles'], 4).tolist()}: {dp['value']:.4f} mm")
    fam = "distinct_poles" if dp["value"] < tp["value"] else "triple_pole"
    out["fl"] = {"family": fam, "poles": out[fam]["poles"], "rmse_mm": out[fam]["rmse_mm"]}

    def bfl(p, rho):
        return lambda u_max: BoundedFeedbackLinearization(poles=(-p,) * 3, rho=rho, u_max=u_max)

    rho_vals = {rho: obj(bfl(tp["p"], rho)) for rho in RHO_GRID}
    rho = min(rho_vals, key=rho_vals.get)
    bp = search_pole(lambda p: obj(bfl(p, rho)))
    if rho_vals[rho] < bp["value"]:  # the grid point is still the best seen
        bp = {"p": tp["p"], "value": rho_vals[rho], "evaluations": bp["evaluations"]}
    out["bounded"] = {"poles": [-bp["p"]] * 3, "rho": rho, "rmse_mm": bp["value"],
                      "rho_grid": {f"{k:g}": v for k, v in rho_vals.items()},
                      "evaluations": bp["evaluations"] + len(RHO_GRID)}
    log(f"  {name}: bounded FL pole -{bp['p']:.4g}, rho {rho:g}: {bp['value']:.4f} mm")
    out["seconds"] = round(time.perf_counter() - t0, 1)
    return out


def load_record(path: str = RECORD) -> dict:
    with open(path) as f:
        return json.load(f)


def run_tuning(n_runs: int = 200, settings=None, record: str = RECORD, table: str = TABLE, log=print) -> dict:
    """Tune ``settings`` (default all) and write the record and its table; settings not tuned now keep their
    earlier entry."""
    names = list(settings or list_settings())
    for n in names:
        get_setting(n)
    validation_seeds(n_runs)
    old = load_record(record) if os.path.exists(record) else {"settings": {}}
    entries = dict(old.get("settings", {}))
    for n in names:
        entries[n] = tune_setting(n, n_runs, log=log)
        entries[n]["git_commit"] = git_commit()
    rec = {"objective": "pooled tracking RMSE (mm), evaluate_controller, terminated runs charged x_limit",
           "filter": FILTER, "seeds": f"validation seeds {VALIDATION_SEEDS.start}.. (first n_runs of each setting)",
           "settings": {n: entries[n] for n in list_settings() if n in entries}}
    atomic_write(record, json.dumps(rec, indent=1) + "\n")
    atomic_write(table, tuned_table(rec))
    return rec


def merge_records(paths, record: str = RECORD, table: str = TABLE) -> dict:
    """Merge the settings of the records at ``paths`` (e.g. from :func:`run_tuning` runs of disjoint settings in
    parallel processes) into ``record`` (later paths win) and rewrite its table."""
    rec = load_record(record) if os.path.exists(record) else None
    entries = dict(rec["settings"]) if rec else {}
    for p in paths:
        other = load_record(p)
        rec = rec or other
        entries.update(other["settings"])
    rec = {**rec, "settings": {n: entries[n] for n in list_settings() if n in entries}}
    atomic_write(record, json.dumps(rec, indent=1) + "\n")
    atomic_write(table, tuned_table(rec))
    return rec

def tuned_table(rec: dict) -> str:
    def poles(p):
        return ", ".join(f"{x:.4g}" for x in p) if len(set(np.round(p, 12))) > 1 else f"{p[0]:.4g} x3"

    rows = []
    for name, e in rec["settings"].items():
        rows.append({"setting": name, "runs": f"{e['n_runs']} (seeds {VALIDATION_SEEDS.start}.."
                                               f"{VALIDATION_SEEDS.start + e['n_runs'] - 1})",
                     "default": e["default"]["rmse_mm"], "tp": poles(e["triple_pole"]["poles"]),
                     "tp_rmse": e["triple_pole"]["rmse_mm"], "dp": poles(e["distinct_poles"]["poles"]),
                     "dp_rmse": e["distinct_poles"]["rmse_mm"], "fl": e["fl"]["family"].replace("_", " "),
                     "b": f"{poles(e['bounded']['poles'])}, rho {e['bounded']['rho']:g}",
                     "b_rmse": e["bounded"]["rmse_mm"], "commit": e.get("git_commit", "?")[:12]})
    cols = ["setting", "runs", "default", "tp", "tp_rmse", "dp", "dp_rmse", "fl", "b", "b_rmse", "commit"]
    heads = ["setting", "validation runs", "default FL (-0.1 x3) RMSE", "tuned triple pole", "RMSE",
             "tuned distinct poles", "RMSE", "tuned FL uses", "bounded FL (pole, rho)", "RMSE", "commit"]
    return ("Tuned gains (objective: pooled tracking RMSE in mm on validation seeds, fed the env's "
            f"{rec['filter']}; written by `needle-gym tune`)\n\n" + markdown_table(rows, cols, heads))


def setting_for_scenario(scenario) -> str:
    """The comparison setting whose tuned gains a study row on ``scenario`` (a name, a Scenario or None) uses:
    the setting that is that scenario unchanged (paper-table3, wide-start, outliers-dropouts), else paper-table3."""
    from needle_gym.studies.settings import SETTINGS

    name = getattr(scenario, "name", scenario)
    s = SETTINGS.get(name)
    return name if s is not None and s.scenario_name == name and s.x0 is None and not s.env_kwargs \
        else "paper-table3"


def tuned_controller(setting_name: str, kind: str = "fl", record: str = RECORD):
    """The controller tuned for ``setting_name`` (``kind`` ``"fl"``: the tuned FL; ``"bounded"``: the tuned
    :class:`~needle_gym.controllers.BoundedFeedbackLinearization`), saturated at the setting's ``u_max``, from the
    record."""
    from needle_gym.controllers import BoundedFeedbackLinearization, FeedbackLinearization

    if kind not in ("fl", "bounded"):
        raise ValueError(f"kind must be 'fl' or 'bounded', got kind={kind!r}")
    setting = get_setting(setting_name)
    entries = load_record(record)["settings"]
    if setting_name not in entries:
        raise ValueError(f"setting {setting_name!r} is not in the tuning record {record} (tuned: {list(entries)}); "
                         "run `needle-gym tune --settings ...`")
    e = entries[setting_name][kind]
    if kind == "fl":
        return FeedbackLinearization(poles=tuple(e["poles"]), u_max=setting.u_max)
    return BoundedFeedbackLinearization(poles=tuple(e["poles"]), rho=e["rho"], u_max=setting.u_max)
