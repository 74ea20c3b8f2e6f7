"""The acceptance summary of issue 10, written by code from the curvature sweep's result files
(:mod:`needle_gym.studies.sweeps`: ``sweep_offline.csv``, ``sweep_loop.csv``, ``run.json``) into
``acceptance.md`` (``needle-gym sweep-curvature --acceptance-only``; the sweep writes it at its end too).

One line per estimation / closed-loop criterion of the issue's "What it must show" (not speed, not tests):
the measured figure(s), the target and ``met`` / ``not met`` (``not measured`` where the sweep lacks the row).
The failure lines give the failures of FL on the true state beside the filter's (a start outside the safe
region fails every row).
"The recommended filter with curvature estimation" is the row ``robust-ukf +k'`` offline (the estimation
study's protocol: FL on the true state drives the needle, every filter on the same measurements) and the rows
``robust-ukf + FL``, ``robust-ukf +k' + FL``, ``robust-ukf +k' + CE-FL`` in the loop; the issue's failure
criteria are decided on those rows. Beside them, the row ``robust-ukf +k' + CE-BFL`` (the same filter under the
curvature-limit-aware FL, :class:`controllers.BoundedFeedbackLinearization`) gets its own lines: where FL on the
true state fails at its curvature limit, it tells whether the filter fails too. So do the rows of the same filter
with its curvature state made consistent (``robust-ukf +k' Q x 0.01`` offline and ``+ CE-BFL`` in the loop, MODEL.md
O17): their NEES, k_hat and failures are given beside, never deciding a line. An estimation criterion
("x error ... the UKF's") is decided on the offline figure, the ratio in the loop (the row against ``ukf + FL``)
is given beside it. NEES "inside the 95 % band" means the time-averaged N-run mean NEES lies inside the band
``[chi2.ppf(0.025, N n) / N, chi2.ppf(0.975, N n) / N]`` of one step's N-run mean (N the runs that did not
fail, n = 4 with the curvature state; :mod:`~needle_gym.studies.consistency`); the fraction of steps whose
N-run mean lies in its band is reported beside it (consistent: about 0.95).
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass

from .consistency import chi2_band
from .store import atomic_write
from .sweeps import BFL, CONSISTENT, CONSISTENT_BFL, ORACLE, ORACLE_BFL, ORACLE_CE, RECOMMENDED

__all__ = ["Criterion", "acceptance_criteria", "read_sweep", "write_acceptance", "ROBUST", "REFERENCE"]

ROBUST = RECOMMENDED  #: the recommended preset
REFERENCE = "ukf"  #: the filter the issue's ratios compare with
LOOP_ROWS = (f"{ROBUST} + FL", f"{ROBUST} +k' + FL", f"{ROBUST} +k' + CE-FL")
RATIO_TARGET = 1.05  # paper-table3 / nominal: within 5 % of the UKF's mean |x error|
CURVATURE_TARGET = (0.90, 1.0, 0.03)  # k_hat within 5 % in >= 90 % of runs; |gamma err| <= 1 deg; final |e| mm
ROBUST_TARGET = 0.7  # noise-jump, outliers-dropouts: x error <= 0.7 x the UKF's


@dataclass(frozen=True)
class Criterion:
    """One line of the summary: ``what`` (the figures measured), ``target`` and ``met`` (None: not measured)."""

    what: str
    target: str
    met: bool | None

    def line(self) -> str:
        verdict = "not measured" if self.met is None else ("met" if self.met else "not met")
        return f"- {self.what} (target {self.target}): **{verdict}**"


def _num(v):
    if isinstance(v, (int, float)):
        return float(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def read_sweep(directory: str) -> tuple[dict, dict, dict]:
    """``(offline, loop, meta)``: ``{(variant, row): {column: value}}`` of ``sweep_offline.csv`` and
    ``sweep_loop.csv`` (numbers as floats; an absent file gives ``{}``) and ``run.json`` (``{}`` if absent)."""
    out = []
    for mode in ("offline", "loop"):
        path = os.path.join(directory, f"sweep_{mode}.csv")
        cells = {}
        if os.path.exists(path):
            with open(path, newline="") as f:
                for r in csv.DictReader(f):
                    cells[(r["variant"], r["row"])] = {k: (v if k in ("variant", "row") else _num(v))
                                                       for k, v in r.items()}
        out.append(cells)
    meta_path = os.path.join(directory, "run.json")
    meta = json.load(open(meta_path)) if os.path.exists(meta_path) else {}
    return out[0], out[1], meta


def _get(cells, variant, row, key):
    v = cells.get((variant, row), {}).get(key, math.nan)
    return v if isinstance(v, float) else _num(v)


def _ratio(cells, variant, row, ref, key):
    a, b = _get(cells, variant, row, key), _get(cells, variant, ref, key)
    return a / b if b > 0 else math.nan, a, b


def _ok(value, target, le=True):
    if not math.isfinite(value):
        return None
    return value <= target if le else value >= target


def _all_failed(cells, variant, row) -> bool:
    """The cell was measured and every one of its runs failed: its error metrics are NaN (no run to score), and
    a target on them is not met (not 'not measured')."""
    c = cells.get((variant, row))
    if c is None:
        return False
    runs, failed = _num(c.get("runs")), _num(c.get("failed"))
    return runs > 0 and failed == runs


def _decide(cells, variant, row, value, target, le=True):
    """:func:`_ok` of a row's metric, False where the row's cell had no run left to score."""
    return False if _all_failed(cells, variant, row) else _ok(value, target, le)


def _f(v, digits=3):
    return "-" if not math.isfinite(v) else f"{v:.{digits}g}"


def _x_ratio(off, loop, variant, key, target, what) -> Criterion:
    """The x-error ratio of ``robust-ukf +k'`` to the UKF offline (decides) and in the loop (beside it)."""
    r, a, b = _ratio(off, variant, f"{ROBUST} +k'", REFERENCE, key)
    lkey = "est_mean_abs" if key == "mean_abs" else key
    rl, _, _ = _ratio(loop, variant, f"{ROBUST} +k' + CE-FL", f"{REFERENCE} + FL", lkey)
    rp, _, _ = _ratio(off, variant, ROBUST, REFERENCE, key)
    return Criterion(f"{variant}: {ROBUST} +k' {what} / UKF's = {_f(r)} ({_f(a, 4)} / {_f(b, 4)} mm; offline); "
                     f"without the curvature state {_f(rp)}; in the loop ({ROBUST} +k' + CE-FL vs ukf + FL) {_f(rl)}",
                     f"<= {target:g}", _decide(off, variant, f"{ROBUST} +k'", r, target))


def _nees_of(off, variant, row):
    """``(mean, fraction of steps in band, lo, hi, runs)`` of a row's time-averaged NEES, or None."""
    c = off.get((variant, row), {})
    m, frac = _num(c.get("nees_mean")), _num(c.get("nees_in_band"))
    n_ok = _num(c.get("runs")) - _num(c.get("failed"))
    if not (math.isfinite(m) and n_ok > 0):
        return None
    lo, hi = (float(x) for x in chi2_band(int(n_ok), 4))
    return m, frac, lo, hi, int(n_ok)


def _nees(off, variant) -> Criterion:
    got = _nees_of(off, variant, f"{ROBUST} +k'")
    if got is None:
        failed = _all_failed(off, variant, f"{ROBUST} +k'")
        return Criterion(f"{variant}: NEES of {ROBUST} +k' inside the 95 % band" + (" (every run failed)" if failed
                                                                                   else ""),
                         "mean NEES in band", False if failed else None)
    m, frac, lo, hi, n_ok = got
    inside = lo <= m <= hi
    alt = _nees_of(off, variant, CONSISTENT)
    beside = "" if alt is None else (f"; {CONSISTENT}: {_f(alt[0], 4)}, "
                                     f"{'inside' if alt[2] <= alt[0] <= alt[3] else 'outside'}, fraction {_f(alt[1])}")
    return Criterion(f"{variant}: NEES of {ROBUST} +k' (offline, n = 4): time-averaged mean {_f(m, 4)}, 95 % band "
                     f"[{lo:.3f}, {hi:.3f}] ({n_ok} runs): {'inside' if inside else 'outside'}; fraction of "
                     f"steps in band {_f(frac)} (consistent: about 0.95){beside}", "mean NEES inside the band", inside)


def _never_fails_beside(fails, row, what, expected) -> Criterion:
    """A row's failures on every variant, on its own line beside the issue's (it decides none of them)."""
    bad = [(v, f) for v, f in fails if f != 0]
    missing = [s for s in expected if s not in {v for v, _ in fails}]
    return Criterion(f"{row} ({what}) in the loop: {len(fails) - len(bad)} of {len(fails)} variants without a failure"
                     + (" (failures: " + ", ".join(f"{v}: {_f(f, 4)}" for v, f in bad) + ")" if bad else "")
                     + (f"; not measured: {', '.join(missing)}" if missing else ""),
                     "no failure on any scenario (beside the line above, not instead of it)",
                     None if not fails else (not bad and not missing))


def acceptance_criteria(offline: dict, loop: dict, meta: dict | None = None) -> list[Criterion]:
    """The criteria of issue 10's "What it must show" on the cells of a sweep (see the module docstring)."""
    meta = meta or {}
    out = []
    for sc in ("paper-table3", "nominal"):
        out.append(_x_ratio(offline, loop, sc, "mean_abs", RATIO_TARGET, "mean |x err|"))
        out.append(_nees(offline, sc))
    cu, row = "curvature-unknown", f"{ROBUST} +k'"
    frac, gamma, final_t = CURVATURE_TARGET
    k = _get(offline, cu, row, "curvature_within_5pct")
    kl = _get(loop, cu, f"{ROBUST} +k' + CE-FL", "curvature_within_5pct")
    kb = _get(loop, cu, BFL, "curvature_within_5pct")
    kc = _get(loop, cu, CONSISTENT_BFL, "curvature_within_5pct")
    bfl_k = (f"; with CE-BFL {_f(100 * kb)} %" if math.isfinite(kb) else "") + (
        f"; with Q x 0.01 and CE-BFL {_f(100 * kc)} %" if math.isfinite(kc) else "")
    out.append(Criterion(f"{cu}: k_hat of {row} within 5 % of k' at t = 60 s in {_f(100 * k)} % of runs (offline; "
                         f"in the loop with CE-FL {_f(100 * kl)} %{bfl_k})", f">= {100 * frac:g} %",
                         _decide(offline, cu, row, k, frac, le=False)))
    g = _get(offline, cu, row, "gamma_abs_deg")
    gl = _get(loop, cu, f"{ROBUST} +k' + CE-FL", "gamma_abs_deg")
    gb = _get(loop, cu, BFL, "gamma_abs_deg")
    bfl_g = f"; with CE-BFL {_f(gb)} deg" if math.isfinite(gb) else ""
    out.append(Criterion(f"{cu}: mean |gamma err| of {row} over the last 50 s = {_f(g)} deg (offline; in the loop "
                         f"with CE-FL {_f(gl)} deg{bfl_g})", f"<= {gamma:g} deg",
                         _decide(offline, cu, row, g, gamma)))
    ratios = meta.get("ratios") or sorted({float(v.split("=")[1]) for v, _ in loop if v.startswith("k'/k =")})
    finals = [(r, _get(loop, f"k'/k = {r:g}", f"{ROBUST} +k' + CE-FL", "final_last10")) for r in ratios]
    nominal_fl = [(r, _get(loop, f"k'/k = {r:g}", f"{ROBUST} + FL", "final_last10")) for r in ratios]
    bfl_finals = [(r, _get(loop, f"k'/k = {r:g}", BFL, "final_last10")) for r in ratios]
    oracle_ce = [(r, _get(loop, f"k'/k = {r:g}", ORACLE_CE, "final_last10"),
                  _get(loop, f"k'/k = {r:g}", ORACLE_CE, "failed")) for r in ratios]
    oracle_bfl = [(r, _get(loop, f"k'/k = {r:g}", ORACLE_BFL, "final_last10")) for r in ratios]
    have = [v for _, v in finals]
    met = None if not have or not all(math.isfinite(v) for v in have) else all(v <= final_t for v in have)
    if any(_all_failed(loop, f"k'/k = {r:g}", f"{ROBUST} +k' + CE-FL") for r in ratios):
        met = False  # a ratio with no run left to score
    cu_final = _get(loop, cu, f"{ROBUST} +k' + CE-FL", "final_last10")
    fails = [(r, _get(loop, f"k'/k = {r:g}", f"{ROBUST} +k' + CE-FL", "failed")) for r in ratios]
    out.append(Criterion(f"{ROBUST} +k' + CE-FL in the loop, final |e| (last 10 s) at k'/k = "
                         + ", ".join(f"{r:g}: {_f(v, 3)} mm" for r, v in finals)
                         + f"; on {cu} {_f(cu_final, 3)} mm (nominal FL on {ROBUST}: "
                         + ", ".join(f"{r:g}: {_f(v, 3)}" for r, v in nominal_fl) + " mm); failed runs of the "
                         "CE-FL row (left out of |e|): " + ", ".join(f"{r:g}: {_f(f, 4)}" for r, f in fails)
                         + "; with CE-BFL: " + ", ".join(f"{r:g}: {_f(v, 3)} mm" for r, v in bfl_finals)
                         + ("; FL fed the true state and the true k' (what certainty equivalence reaches with "
                            "perfect information): " + ", ".join(f"{r:g}: {_f(v, 3)} mm ({_f(f, 4)} failed)"
                                                                 for r, v, f in oracle_ce)
                            if any(math.isfinite(v) for _, v, _ in oracle_ce) else "")
                         + ("; CE-BFL fed them: " + ", ".join(f"{r:g}: {_f(v, 3)} mm" for r, v in oracle_bfl)
                            if any(math.isfinite(v) for _, v in oracle_bfl) else ""),
                         f"<= {final_t:g} mm at every k'/k", met))
    out.append(_x_ratio(offline, loop, "noise-jump", "x_err_after30", ROBUST_TARGET,
                        "mean |x err| after the jump (t >= 30 s)"))
    od = "outliers-dropouts"
    fails = [(r, _get(loop, od, r, "failed"), _get(loop, od, r, "runs")) for r in LOOP_ROWS]
    fl = [f for _, f, _ in fails]
    met = None if not all(math.isfinite(f) for f in fl) else sum(fl) == 0
    ukf_f = _get(loop, od, f"{REFERENCE} + FL", "failed")
    asvd_f = _get(loop, od, "asvd-ukf + FL", "failed")
    out.append(Criterion(f"{od}: failures in the loop " + ", ".join(f"{r}: {_f(f, 4)}/{_f(n, 4)}"
                                                                      for r, f, n in fails)
                         + f" (ukf + FL: {_f(ukf_f, 4)}, asvd-ukf + FL: {_f(asvd_f, 4)})", "0", met))
    out.append(_x_ratio(offline, loop, od, "mean_abs", ROBUST_TARGET, "mean |x err|"))
    variants = list(dict.fromkeys(v for v, _ in loop))
    bad, measured = [], []
    bfl = [(v, _get(loop, v, BFL, "failed")) for v in variants if (v, BFL) in loop]
    for v in variants:
        fl = [(r, _get(loop, v, r, "failed")) for r in LOOP_ROWS if (v, r) in loop]
        if not fl:
            continue
        measured.append(v)
        n = sum(f for _, f in fl)
        if not n == 0:
            bad.append(v)
        oracles = [f"{label}: {_f(f, 4)}" for label, f in (("FL on the true state", _get(loop, v, ORACLE, "failed")),
                                                            ("fed the true k' too", _get(loop, v, ORACLE_CE, "failed")))
                   if math.isfinite(f)]
        out.append(Criterion(f"{v}: {ROBUST} failures in the loop " + ", ".join(f"{r}: {_f(f, 4)}" for r, f in fl)
                             + (f" ({'; '.join(oracles)})" if oracles else ""),
                             "0", None if not all(math.isfinite(f) for _, f in fl) else n == 0))
    expected = meta.get("scenarios", []) + meta.get("recommended_scenarios", [])
    missing = [s for s in expected if s not in measured]
    out.append(Criterion(f"{ROBUST} never fails in the loop: {len(measured) - len(bad)} of {len(measured)} variants "
                         f"without a failure" + (f" (failures on {', '.join(bad)})" if bad else "")
                         + (f"; not measured: {', '.join(missing)}" if missing else ""),
                         "no failure on any scenario", None if not measured else (not bad and not missing)))
    out.append(_never_fails_beside(bfl, BFL, "the recommended filter under the curvature-limit-aware FL",
                                   expected))
    consistent = [(v, _get(loop, v, CONSISTENT_BFL, "failed")) for v in variants if (v, CONSISTENT_BFL) in loop]
    if consistent:
        out.append(_never_fails_beside(consistent, CONSISTENT_BFL, "its curvature state made consistent",
                                       expected))
    return out


def write_acceptance(directory: str = "results/curvature_sweep") -> str:
    """Read the sweep's result files in ``directory`` and write ``directory/acceptance.md`` and the README's table
    ``directory/summary.md`` (:mod:`~needle_gym.studies.sweep_summary`); returns the text of acceptance.md."""
    from .sweep_summary import summary_table

    offline, loop, meta = read_sweep(directory)
    if not offline and not loop:
        raise ValueError(f"directory must hold the sweep's sweep_offline.csv / sweep_loop.csv, got {directory!r}")
    crit = acceptance_criteria(offline, loop, meta)
    runs = meta.get("n_runs", "?")
    n_met = sum(c.met is True for c in crit)
    text = (f"# Issue 10 acceptance: the curvature sweep ({runs} runs per cell, seeds {meta.get('seed', 0)}.."
            f"{meta.get('seed', 0) + runs - 1 if isinstance(runs, int) else '?'} in every row)\n\n"
            f"Written by `needle_gym.studies.acceptance` from `sweep_offline.csv`, `sweep_loop.csv`, `run.json`. "
            f"{n_met} of {len(crit)} lines met. Estimation criteria are decided on the offline figure (FL on the "
            f"true state drives the needle); NEES 'inside' means the time-averaged mean lies inside the 95 % band "
            f"of one step's N-run mean.\n\n" + "\n".join(c.line() for c in crit) + "\n")
    if meta.get("cut"):
        text += f"\nCells cut by the sweep's time budget ({len(meta['cut'])}): " + "; ".join(meta["cut"]) + "\n"
    summary = (f"# The curvature sweep, summarised ({runs} runs per cell)\n\nWritten by "
               f"`needle_gym.studies.sweep_summary` from the files `acceptance.md` is written from.\n\n"
               + summary_table(offline, loop))
    atomic_write(os.path.join(directory, "acceptance.md"), text)
    atomic_write(os.path.join(directory, "summary.md"), summary)
    return text
