"""The study subcommands: ``reproduce``, ``closed-loop``, ``sweep-curvature``, ``tune``, ``baselines``,
``tune-stack`` and ``stack`` (each an ``add_<name>`` adding its options and a ``run_<name>`` running it)."""

from __future__ import annotations

import argparse
import sys

from needle_gym.cli.arguments import (
    PROG,
    add_study_options,
    policy_rows,
    positive_int,
    positive_number,
    run_study,
    show_progress,
    tuning_command,
)

__all__ = ["add_report", "cmd_report", "add_reproduce", "cmd_reproduce", "add_closed_loop", "cmd_closed_loop",
           "add_sweep_curvature", "cmd_sweep_curvature", "add_tune", "cmd_tune", "add_baselines", "cmd_baselines",
           "add_tune_stack", "cmd_tune_stack", "add_stack", "cmd_stack", "add_target3d", "cmd_target3d"]


def add_reproduce(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=positive_int(2), default=1000, help="Monte Carlo runs per table cell (paper: 50)")
    p.add_argument("--sweep-runs", type=positive_int(2), default=300, help="runs per cell of the sensitivity sweep")
    add_study_options(p, "results/paper")


def cmd_reproduce(a: argparse.Namespace) -> int:
    from needle_gym.studies.paper import run_paper_study

    r, rc = run_study("reproduce", a, lambda ex: run_paper_study(
        a.out, n_runs=a.runs, seed=a.seed, sweep_runs=a.sweep_runs, resume=not a.no_resume, progress=show_progress(a),
        figures=not a.no_figures, max_time=a.max_time, executor=ex))
    if r is None:
        return rc
    print()
    for md in r["tables"].values():
        print(md)
    print(f"paper reproduction: {r['seconds']:.1f} s ({r['cells_computed']} cells computed, {r['cells_reused']} "
          f"reused), results in {a.out}/")
    return 0


def add_closed_loop(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=positive_int(2), default=200, help="Monte Carlo runs per row and scenario")
    p.add_argument("--no-policies", action="store_true", help="leave out the shipped RL policies")
    add_study_options(p, "results/closed_loop")


def cmd_closed_loop(a: argparse.Namespace) -> int:
    from needle_gym.studies.closed_loop import run_closed_loop_study

    extra = {} if a.no_policies else policy_rows()
    r, rc = run_study("closed-loop", a, lambda ex: run_closed_loop_study(
        a.out, n_runs=a.runs, seed=a.seed, extra_rows=extra, resume=not a.no_resume, progress=show_progress(a),
        figures=not a.no_figures, max_time=a.max_time, executor=ex))
    if r is None:
        return rc
    print()
    print(r["markdown"])
    print(f"closed-loop study: {r['seconds']:.1f} s, results in {a.out}/")
    return 0


ratio = positive_number("a curvature ratio k'/k > 0", "a finite ratio k'/k > 0")


def add_sweep_curvature(p: argparse.ArgumentParser) -> None:
    from needle_gym.studies.sweeps import EXTRA_SCENARIOS, RATIOS

    p.add_argument("--runs", type=positive_int(2), default=200, help="Monte Carlo runs per cell")
    p.add_argument("--ratios", type=ratio, nargs="+", default=list(RATIOS),
                   help=f"true/nominal curvature ratios k'/k (default {' '.join(f'{r:g}' for r in RATIOS)})")
    p.add_argument("--filters", nargs="+", default=None,
                   help="filter presets (default: needle_gym.filters.list_filters())")
    p.add_argument("--scenarios", nargs="*", default=list(EXTRA_SCENARIOS),
                   help=f"named scenarios swept as well, every row (default {' '.join(EXTRA_SCENARIOS)})")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--offline-only", action="store_true", help="only the offline estimation rows")
    mode.add_argument("--loop-only", action="store_true", help="only the closed-loop rows")
    p.add_argument("--named-only", action="store_true",
                   help="not the recommended filter in the loop on every other scenario of list_scenarios()")
    p.add_argument("--summary-only", action="store_true",
                   help="only write OUT/summary.md (the sweep summarised) from the result files")
    p.add_argument("--budget", type=positive_number("a wall time in seconds > 0", "a finite time > 0"), default=None,
                   help="no new cell starts after this many seconds (the recommended filter's first; the rest is cut)")
    add_study_options(p, "results/curvature_sweep", figures=False)


def cmd_sweep_curvature(a: argparse.Namespace) -> int:
    from needle_gym import filters
    from needle_gym.studies.sweeps import run_curvature_sweep

    bad = [f for f in (a.filters or []) if f not in filters.list_filters()]
    if bad:
        print(f"{PROG} sweep-curvature: --filters must be among {filters.list_filters()}, got {bad}", file=sys.stderr)
        return 2
    from needle_gym import list_scenarios
    from needle_gym.studies.sweep_summary import write_summary

    bad = [s for s in a.scenarios if s not in list_scenarios()]
    if bad:
        print(f"{PROG} sweep-curvature: --scenarios must be among {list_scenarios()}, got {bad}", file=sys.stderr)
        return 2
    if a.summary_only:
        try:
            print(write_summary(a.out))
        except ValueError as exc:
            print(f"{PROG} sweep-curvature: {exc}", file=sys.stderr)
            return 2
        return 0
    r, rc = run_study("sweep-curvature", a, lambda ex: run_curvature_sweep(
        a.out, n_runs=a.runs, seed=a.seed, ratios=a.ratios, filter_names=a.filters, scenarios=a.scenarios,
        offline=not a.loop_only, in_loop=not a.offline_only, all_scenarios=not a.named_only, budget=a.budget,
        resume=not a.no_resume, progress=show_progress(a), max_time=a.max_time, executor=ex))
    if r is None:
        return rc
    print(f"curvature sweep: {r['seconds']:.1f} s ({r['cells_computed']} cells computed, {r['cells_reused']} "
          f"reused), results in {a.out}/: {', '.join(r['files'])}")
    if r["files"]:
        write_summary(a.out)
        print(f"summary: {a.out}/summary.md")
    return 0


def add_tune(p: argparse.ArgumentParser) -> None:
    from needle_gym.studies.settings import list_settings

    p.add_argument("--runs", type=positive_int(2), default=200, help="validation runs per evaluation (at most 500)")
    p.add_argument("--settings", nargs="+", default=None, choices=list_settings(), metavar="SETTING",
                   help=f"settings to tune (default all: {', '.join(list_settings())})")


def cmd_tune(a: argparse.Namespace) -> int:
    from needle_gym.studies.tuning import RECORD, TABLE, run_tuning, tuned_table

    return tuning_command("tune", lambda: run_tuning(a.runs, a.settings), tuned_table, RECORD, TABLE)


def add_baselines(p: argparse.ArgumentParser) -> None:
    from needle_gym.studies.settings import list_settings

    p.add_argument("--runs", type=positive_int(2), default=1000, help="test runs per row (seeds 0 .. runs - 1)")
    p.add_argument("--settings", nargs="+", default=None, choices=list_settings(), metavar="SETTING",
                   help="settings (default all)")
    p.add_argument("--out", default="results/baselines", help="output folder (default results/baselines)")
    p.add_argument("--no-resume", action="store_true", help="recompute every cell")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--no-policies", action="store_true", help="leave out the shipped RL policies")
    which.add_argument("--only-policies", action="store_true",
                       help="only the shipped RL policies' rows (after a retraining; use another --out)")


def cmd_baselines(a: argparse.Namespace) -> int:
    from needle_gym.studies.baselines import run_baselines

    extra = {} if a.no_policies else policy_rows("baseline_rows")
    r = run_baselines(a.out, n_runs=a.runs, settings=a.settings, resume=not a.no_resume, extra_rows=extra,
                      builtin=not a.only_policies)
    print(r["markdown"])
    print(f"baselines: {r['seconds']:.0f} s, results in {a.out}/")
    return 0


def add_tune_stack(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=positive_int(2), default=100, help="validation runs per cell for the grid")
    p.add_argument("--refine-runs", type=positive_int(2), default=300, help="validation runs per cell to refine")
    p.add_argument("--u-max", type=float, default=0.5, choices=(0.5, 0.01), help="the gain set to tune (rad/s)")
    p.add_argument("--workers", type=positive_int(1), default=2, help="processes evaluating the cells")


def cmd_tune_stack(a: argparse.Namespace) -> int:
    from needle_gym.studies.stack_tuning import RECORD, TABLE, run_stack_tuning, stack_tuning_table

    return tuning_command("tune-stack", lambda: run_stack_tuning(a.runs, a.refine_runs, u_max=a.u_max,
                                                                  workers=a.workers),
                           stack_tuning_table, RECORD, TABLE)


def add_stack(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=positive_int(2), default=1000,
                   help="test runs per cell (seeds seed .. seed + runs - 1)")
    p.add_argument("--sweep-dir", default="results/curvature_sweep", help="the curvature sweep's results")
    p.add_argument("--baselines-dir", default="results/baselines", help="the baselines table's results")
    add_study_options(p, "results/stack", figures=False)


def cmd_stack(a: argparse.Namespace) -> int:
    from needle_gym.studies.stack_table import run_stack_table

    try:
        r, rc = run_study("stack", a, lambda ex: run_stack_table(
            a.out, n_runs=a.runs, seed=a.seed, sweep_dir=a.sweep_dir, baselines_dir=a.baselines_dir,
            resume=not a.no_resume, progress=show_progress(a), max_time=a.max_time, executor=ex))
    except ValueError as exc:
        print(f"{PROG} stack: {exc}", file=sys.stderr)
        return 2
    if r is None:
        return rc
    print(r["markdown"])
    print(f"stack: {r['seconds']:.0f} s, results in {a.out}/")
    return 0


def add_report(p: argparse.ArgumentParser) -> None:
    p.add_argument("--results", default="results", help="what the studies wrote (default results)")
    p.add_argument("--docs", default="docs", help="the documentation folder (default docs)")
    p.add_argument("--readme", default="README.md", help="the README whose headline block to rewrite ('' : none)")


def cmd_report(a: argparse.Namespace) -> int:
    from needle_gym.studies.report import write_report

    try:
        written = write_report(a.results, a.docs, a.readme or None)
    except (OSError, ValueError, KeyError) as err:
        print(f"{PROG} report: {err}", file=sys.stderr)
        return 2
    print("\n".join(written) if written else f"nothing to write: the pages and figures of {a.results} are up to date")
    return 0


def add_target3d(p: argparse.ArgumentParser) -> None:
    from needle_gym.studies.target3d import DEFAULT_RATIOS, DEFAULT_SCENARIOS, DEFAULT_SEED, ROWS

    p.add_argument("--runs", type=positive_int(2), default=1000,
                   help="runs per cell (test seeds seed .. seed + runs - 1)")
    p.add_argument("--scenarios", nargs="+", default=list(DEFAULT_SCENARIOS),
                   help=f"3-D scenarios (default {' '.join(DEFAULT_SCENARIOS)})")
    p.add_argument("--ratios", type=ratio, nargs="*", default=list(DEFAULT_RATIOS),
                   help="curvature ratios k'/k swept on 'obstacles' (default "
                        f"{' '.join(f'{r:g}' for r in DEFAULT_RATIOS)})")
    p.add_argument("--rows", nargs="+", choices=list(ROWS), default=None, metavar="ROW",
                   help="the controllers (default all: " + "; ".join(ROWS) + ")")
    add_study_options(p, "results/target3d")
    p.set_defaults(seed=DEFAULT_SEED)  # seeds 0-1999 ran while the controllers were written (the study's module)


def cmd_target3d(a: argparse.Namespace) -> int:
    from needle_gym.studies.target3d import run_target3d_study

    r, rc = run_study("target3d", a, lambda ex: run_target3d_study(
        a.out, n_runs=a.runs, seed=a.seed, scenarios=a.scenarios, ratios=a.ratios, rows=a.rows, resume=not a.no_resume,
        progress=show_progress(a), figures=not a.no_figures, max_time=a.max_time, executor=ex))
    if r is None:
        return rc
    print()
    print(r["markdown"])
    print(f"3-D targeting study: {r['seconds']:.1f} s, results in {a.out}/")
    return 0
