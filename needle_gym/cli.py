"""The ``needle-gym`` command: the package's jobs as subcommands (``[project.scripts]`` in pyproject.toml).

    needle-gym reproduce    the paper's Tables 1-4, Figs. 2-8 and the sensitivity sweep -> results/paper/
    needle-gym closed-loop  each filter in the loop of feedback linearisation (and the shipped policies)
                            -> results/closed_loop/
    needle-gym sweep-curvature  every filter offline and in the loop at true curvature k' = r k, r in
                            {0.4, 0.7, 1, 1.5, 2.4} (and curvature-unknown, noise-jump) -> results/curvature_sweep/
    (reproduce, closed-loop and sweep-curvature take ``--ray [ADDRESS]``: the cells as Ray tasks, same results)
    needle-gym tune         tune FL's gains per comparison setting (validation seeds) -> tuned_gains.json
    needle-gym baselines    default / tuned / bounded FL per setting on test seeds -> results/baselines/
    needle-gym tune-stack   the recommended stack's one gain set, tuned over every condition -> recommended_gains.json
    needle-gym stack        the recommended stack beside the best row of every cell -> results/stack/
    needle-gym demo         ``make demo``: reproduce, then closed-loop, both with their defaults
    needle-gym train        train an SB3 policy (needs the ``rl`` extra; options: ``needle-gym train --help``)
    needle-gym evaluate     evaluate a saved policy (needs the ``rl`` extra)
    needle-gym sweep        RL seeds / hyperparameter search on Ray Tune (``rl`` and ``distributed`` extras)
    needle-gym bench        the speed figures against outside references (the README's table)

Every subcommand has ``--help``. Without the console script (not installed): ``python -m needle_gym.cli ...``.
``main(argv)`` returns the exit code, so scripts and tests can call it. Heavy modules (the studies, matplotlib,
stable-baselines3) are imported only by the subcommand that needs them.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from collections.abc import Sequence

__all__ = ["main", "build_parser", "SUBCOMMANDS"]

PROG = "needle-gym"

#: Subcommands whose options belong to another module: the rest of the command line is handed to it unparsed
#: (so ``needle-gym train --help`` prints the trainer's own options).
_PASSTHROUGH = {
    "train": ("train_main", "train an RL policy with stable-baselines3 (rl extra; see train --help)"),
    "evaluate": ("evaluate_main", "evaluate a saved RL policy (rl extra; see evaluate --help)"),
    "sweep": ("sweep_main", "RL seeds / hyperparameter search on Ray Tune (rl + distributed extras; sweep --help)"),
}


def _positive(minimum: int):
    """An argparse type: an integer >= ``minimum`` (the message names the value and the bound)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


def _positive_number(expected: str, bound: str):
    """An argparse type: a finite number > 0 (the messages say what was ``expected`` and the ``bound``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if not (value > 0 and value < float("inf")):
            raise argparse.ArgumentTypeError(f"must be {bound}, got {text!r}")
        return value

    return parse


_max_time = _positive_number("a time in s > 0", "a finite time > 0 s")


# ------------------------------------------------------------------------------------------------- reproduce


def _add_study_options(p: argparse.ArgumentParser, out: str, figures: bool = True) -> None:
    """The options the studies share (after their own ``--runs``); ``--no-figures`` if they draw ``figures``."""
    p.add_argument("--seed", type=int, default=0, help="run i uses seed + i")
    p.add_argument("--out", default=out, help=f"output folder (default {out})")
    p.add_argument("--no-resume", action="store_true", help="recompute every cell (default: reuse finished ones)")
    if figures:
        p.add_argument("--no-figures", action="store_true", help="tables only, no PNG figures")
    p.add_argument("--progress", action="store_true", help="progress bars")
    p.add_argument("--max-time", type=_max_time, default=None,
                   help="shorten every episode to this many seconds (a smoke run; default: the scenarios' 100 s)")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="compute the cells as Ray tasks (distributed extra): on the cluster at ADDRESS (HEAD:PORT), "
                        "or without ADDRESS on a local Ray started here; same results as without --ray")
    p.add_argument("--ray-cpus", type=_positive(1), default=None,
                   help="CPUs of the local Ray started by --ray without ADDRESS (default: all)")


def _executor(a: argparse.Namespace):
    """The executor of ``--ray [ADDRESS]`` (None: serial), or an error message."""
    if a.ray is None:
        if a.ray_cpus is not None:
            return None, "--ray-cpus needs --ray (a local Ray)"
        return None, None
    if a.ray and a.ray_cpus is not None:
        return None, "--ray-cpus is for a local Ray (--ray without ADDRESS); a cluster has its own CPUs"
    try:
        from needle_gym.studies.executor import RayExecutor

        return RayExecutor(address=a.ray or None, num_cpus=a.ray_cpus), None
    except ImportError as err:
        return None, str(err)


def _run_study(name: str, a: argparse.Namespace, run):
    """``run(executor)`` on the executor of ``--ray``; a failed cell is reported, exit code 1."""
    from needle_gym.studies.executor import CellsFailed

    executor, error = _executor(a)
    if error:
        print(f"{PROG} {name}: {error}", file=sys.stderr)
        return None, 2
    try:
        result = run(executor)
        if executor is not None:
            print(f"ray: the cells ran on {len(executor.nodes_used())} node(s)")
        return result, 0
    except CellsFailed as exc:
        print(f"{PROG} {name}: {exc}", file=sys.stderr)
        return None, 1
    finally:
        if executor is not None:
            executor.close()


def _add_reproduce(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=_positive(2), default=1000, help="Monte Carlo runs per table cell (paper: 50)")
    p.add_argument("--sweep-runs", type=_positive(2), default=300, help="runs per cell of the sensitivity sweep")
    _add_study_options(p, "results/paper")


def _reproduce(a: argparse.Namespace) -> int:
    from needle_gym.studies.paper import run_paper_study

    r, rc = _run_study("reproduce", a, lambda ex: run_paper_study(
        a.out, n_runs=a.runs, seed=a.seed, sweep_runs=a.sweep_runs, resume=not a.no_resume, progress=a.progress,
        figures=not a.no_figures, max_time=a.max_time, executor=ex))
    if r is None:
        return rc
    print()
    for md in r["tables"].values():
        print(md)
    print(f"paper reproduction: {r['seconds']:.1f} s ({r['cells_computed']} cells computed, {r['cells_reused']} "
          f"reused), results in {a.out}/")
    return 0


# ----------------------------------------------------------------------------------------------- closed-loop


def _add_closed_loop(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=_positive(2), default=200, help="Monte Carlo runs per row and scenario")
    p.add_argument("--no-policies", action="store_true", help="leave out the shipped RL policies")
    _add_study_options(p, "results/closed_loop")


def _policy_rows(kind: str = "closed_loop_rows") -> dict:
    """Rows for the shipped RL policies (``needle_gym.rl.shipped.closed_loop_rows`` or ``baseline_rows``), if they
    and the RL extra are there."""
    try:
        from needle_gym.rl import shipped
    except ImportError:  # no rl extra
        return {}
    return getattr(shipped, kind)()


def _closed_loop(a: argparse.Namespace) -> int:
    from needle_gym.studies.closed_loop import run_closed_loop_study

    extra = {} if a.no_policies else _policy_rows()
    r, rc = _run_study("closed-loop", a, lambda ex: run_closed_loop_study(
        a.out, n_runs=a.runs, seed=a.seed, extra_rows=extra, resume=not a.no_resume, progress=a.progress,
        figures=not a.no_figures, max_time=a.max_time, executor=ex))
    if r is None:
        return rc
    print()
    print(r["markdown"])
    print(f"closed-loop study: {r['seconds']:.1f} s, results in {a.out}/")
    return 0


# ------------------------------------------------------------------------------------------- sweep-curvature


_ratio = _positive_number("a curvature ratio k'/k > 0", "a finite ratio k'/k > 0")


def _add_sweep_curvature(p: argparse.ArgumentParser) -> None:
    from needle_gym.studies.sweeps import EXTRA_SCENARIOS, RATIOS

    p.add_argument("--runs", type=_positive(2), default=200, help="Monte Carlo runs per cell")
    p.add_argument("--ratios", type=_ratio, nargs="+", default=list(RATIOS),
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
    p.add_argument("--budget", type=_positive_number("a wall time in seconds > 0", "a finite time > 0"), default=None,
                   help="no new cell starts after this many seconds (the recommended filter's first; the rest is cut)")
    _add_study_options(p, "results/curvature_sweep", figures=False)


def _sweep_curvature(a: argparse.Namespace) -> int:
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
    r, rc = _run_study("sweep-curvature", a, lambda ex: run_curvature_sweep(
        a.out, n_runs=a.runs, seed=a.seed, ratios=a.ratios, filter_names=a.filters, scenarios=a.scenarios,
        offline=not a.loop_only, in_loop=not a.offline_only, all_scenarios=not a.named_only, budget=a.budget,
        resume=not a.no_resume, progress=a.progress, max_time=a.max_time, executor=ex))
    if r is None:
        return rc
    print(f"curvature sweep: {r['seconds']:.1f} s ({r['cells_computed']} cells computed, {r['cells_reused']} "
          f"reused), results in {a.out}/: {', '.join(r['files'])}")
    if r["files"]:
        write_summary(a.out)
        print(f"summary: {a.out}/summary.md")
    return 0


# ------------------------------------------------------------------------------------------- tune, baselines


def _add_tune(p: argparse.ArgumentParser) -> None:
    from needle_gym.studies.settings import list_settings

    p.add_argument("--runs", type=_positive(2), default=200, help="validation runs per evaluation (at most 500)")
    p.add_argument("--settings", nargs="+", default=None, choices=list_settings(), metavar="SETTING",
                   help=f"settings to tune (default all: {', '.join(list_settings())})")


def _tune(a: argparse.Namespace) -> int:
    from needle_gym.studies.tuning import RECORD, TABLE, run_tuning, tuned_table

    return _tuning_command("tune", lambda: run_tuning(a.runs, a.settings), tuned_table, RECORD, TABLE)


def _tuning_command(name: str, run, table, record: str, table_path: str) -> int:
    """Run a tuning (``run() -> record``), print its table; a ``ValueError`` is the command's error (exit 2)."""
    t0 = time.perf_counter()
    try:
        rec = run()
    except ValueError as exc:
        print(f"{PROG} {name}: {exc}", file=sys.stderr)
        return 2
    print(table(rec))
    print(f"{name}: {time.perf_counter() - t0:.0f} s; record {record}, table {table_path}")
    return 0


def _add_baselines(p: argparse.ArgumentParser) -> None:
    from needle_gym.studies.settings import list_settings

    p.add_argument("--runs", type=_positive(2), default=1000, help="test runs per row (seeds 0 .. runs - 1)")
    p.add_argument("--settings", nargs="+", default=None, choices=list_settings(), metavar="SETTING",
                   help="settings (default all)")
    p.add_argument("--out", default="results/baselines", help="output folder (default results/baselines)")
    p.add_argument("--no-resume", action="store_true", help="recompute every cell")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--no-policies", action="store_true", help="leave out the shipped RL policies")
    which.add_argument("--only-policies", action="store_true",
                       help="only the shipped RL policies' rows (after a retraining; use another --out)")


def _baselines(a: argparse.Namespace) -> int:
    from needle_gym.studies.baselines import run_baselines

    extra = {} if a.no_policies else _policy_rows("baseline_rows")
    r = run_baselines(a.out, n_runs=a.runs, settings=a.settings, resume=not a.no_resume, extra_rows=extra,
                      builtin=not a.only_policies)
    print(r["markdown"])
    print(f"baselines: {r['seconds']:.0f} s, results in {a.out}/")
    return 0


def _add_tune_stack(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=_positive(2), default=100, help="validation runs per cell for the grid")
    p.add_argument("--refine-runs", type=_positive(2), default=300, help="validation runs per cell to refine")
    p.add_argument("--u-max", type=float, default=0.5, choices=(0.5, 0.01), help="the gain set to tune (rad/s)")
    p.add_argument("--workers", type=_positive(1), default=2, help="processes evaluating the cells")


def _tune_stack(a: argparse.Namespace) -> int:
    from needle_gym.studies.stack_tuning import RECORD, TABLE, run_stack_tuning, stack_tuning_table

    return _tuning_command("tune-stack", lambda: run_stack_tuning(a.runs, a.refine_runs, u_max=a.u_max,
                                                                  workers=a.workers),
                           stack_tuning_table, RECORD, TABLE)


def _add_stack(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=_positive(2), default=1000, help="test runs per cell (seeds seed .. seed + runs - 1)")
    p.add_argument("--sweep-dir", default="results/curvature_sweep", help="the curvature sweep's results")
    p.add_argument("--baselines-dir", default="results/baselines", help="the baselines table's results")
    _add_study_options(p, "results/stack", figures=False)


def _stack(a: argparse.Namespace) -> int:
    from needle_gym.studies.stack_table import run_stack_table

    try:
        r, rc = _run_study("stack", a, lambda ex: run_stack_table(
            a.out, n_runs=a.runs, seed=a.seed, sweep_dir=a.sweep_dir, baselines_dir=a.baselines_dir,
            resume=not a.no_resume, progress=a.progress, max_time=a.max_time, executor=ex))
    except ValueError as exc:
        print(f"{PROG} stack: {exc}", file=sys.stderr)
        return 2
    if r is None:
        return rc
    print(r["markdown"])
    print(f"stack: {r['seconds']:.0f} s, results in {a.out}/")
    return 0


# ------------------------------------------------------------------------------------------------------ demo


def _demo(a: argparse.Namespace) -> int:
    parser = build_parser()
    t0 = time.perf_counter()
    rc = _reproduce(parser.parse_args(["reproduce"]))
    rc |= _closed_loop(parser.parse_args(["closed-loop"]))
    print(f"\nmake demo: {time.perf_counter() - t0:.0f} s. Results: results/paper/ (tables, figures, sensitivity) and "
          "results/closed_loop/; what they mean: REPRODUCTION.md and README.md.")
    return rc


# ----------------------------------------------------------------------------------------------------- bench


def _add_bench(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repeats", type=_positive(1), default=5, help="timed runs per figure (median reported)")
    p.add_argument("--quick", action="store_true", help="fewer steps per run (a smoke run, noisier)")
    p.add_argument("--json", help="also write the rows to this JSON file")


def _bench_sections():
    from needle_gym.bench import env as env_bench
    from needle_gym.bench import filters as filter_bench
    from needle_gym.bench import studies as study_bench

    yield "environment", env_bench.run
    yield "filters", filter_bench.run
    yield "studies", study_bench.run  # Ray inside a loopback-only namespace; its rows say so if skipped
    try:  # the RL extra (stable-baselines3, torch)
        from needle_gym.bench import sb3_vec_env as rl_bench
    except ImportError as err:
        print(f"(rl section skipped: {err})")
        return
    yield "rl", rl_bench.run


def _bench(a: argparse.Namespace) -> int:
    stamp = f"{datetime.date.today()}, {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    print(f"# needle-gym benchmark ({stamp})\n")
    print("| section | figure | value | unit | ratio | target | met |")
    print("|---|---|---:|---|---:|---|---|")
    rows = []
    for section, run in _bench_sections():
        kwargs = {"repeats": a.repeats}
        if "quick" in run.__code__.co_varnames:
            kwargs["quick"] = a.quick
        for row in run(**kwargs):
            row["section"] = section
            rows.append(row)
            ratio = f"{row['ratio']:.3g}" if "ratio" in row else ""
            met = {True: "yes", False: "NO"}.get(row.get("ok"), "-")
            print(f"| {section} | {row['name']} | {row['value']:,.4g} | {row['unit']} | {ratio} | "
                  f"{row.get('target', '-')} | {met} |", flush=True)
    if a.json:
        tmp = a.json + ".tmp"
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(tmp, "w") as f:
            json.dump({"machine": stamp, "rows": rows}, f, indent=1, default=float)
        os.replace(tmp, a.json)
    return 0 if all(r.get("ok", True) for r in rows) else 1


# ------------------------------------------------------------------------------------------------ the parser

#: name -> (one-line help, description, function adding the options or None, function running the namespace)
SUBCOMMANDS = {
    "reproduce": (
        "the paper's Tables 1-4, Figs. 2-8 and the sensitivity sweep -> results/paper/",
        "Regenerate the paper's Tables 1-4 (Markdown, CSV), Figs. 2-8 (PNG) and the sensitivity sweep into "
        "results/paper/. An interrupted run resumes from the cells it finished (--no-resume recomputes "
        "everything). What the tables mean: REPRODUCTION.md.", _add_reproduce, _reproduce),
    "closed-loop": (
        "each filter in the loop of feedback linearisation -> results/closed_loop/",
        "Estimation and tracking together: each filter (and the oracle, and the shipped RL policies if the rl "
        "extra is installed) in the loop of the feedback-linearising controller, on the paper's scenario and the "
        "harder ones, into results/closed_loop/.", _add_closed_loop, _closed_loop),
    "sweep-curvature": (
        "every filter offline and in the loop under a curvature mismatch -> results/curvature_sweep/",
        "The curvature-mismatch sweep: the true curvature is k' = r k (r = k'/k, default 0.4 0.7 1 1.5 2.4: "
        "radius of curvature 305 ... 51 mm) on paper-table3, the filters and the controller told the nominal k; "
        "every filter offline (the estimation study's protocol) and in the loop of feedback linearisation (with "
        "the nominal curvature and, where the engine offers curvature estimation, the certainty-equivalence FL), "
        "plus the scenarios curvature-unknown and noise-jump where they exist. Tables with NEES/NIS into "
        "results/curvature_sweep/ (resumable).", _add_sweep_curvature, _sweep_curvature),
    "tune": (
        "tune FL's gains per comparison setting on validation seeds -> needle_gym/studies/tuned_gains.json",
        "Tune feedback linearisation's gains (triple pole, distinct poles, the bounded FL's pole and rho) per "
        "comparison setting by minimising the tracking RMSE on validation seeds 5000.. only (the env's ASVD-UKF "
        "estimate); writes the packaged record needle_gym/studies/tuned_gains.json and tuned_gains.md.",
        _add_tune, _tune),
    "baselines": (
        "default, tuned and bounded FL, MPC and the RL policies per comparison setting on test seeds "
        "-> results/baselines/",
        "The baselines table: per comparison setting, default FL, tuned FL, the tuned bounded FL, MPC (on the "
        "first 200 runs) and the shipped RL policies of the setting's u_max, on test seeds 0 .. runs - 1, all "
        "fed the env's ASVD-UKF: tracking RMSE, per-run 95 % interval, terminations, final |e|, into "
        "results/baselines/baselines.md and .csv.", _add_baselines, _baselines),
    "tune-stack": (
        "tune the recommended stack's one gain set over every condition (validation seeds) "
        "-> needle_gym/recommended_gains.json",
        "Tune the recommended stack (needle_gym.recommended: robust-ukf with the curvature state, the scheduled "
        "curvature-limit-aware FL) jointly over every scenario and curvature ratio on validation seeds 5000.. "
        "(objective: the worst cell's final error over its target, RMSE over 1.1x the tuned baselines', plus one "
        "per failed run); writes the packaged record needle_gym/recommended_gains.json and its table.",
        _add_tune_stack, _tune_stack),
    "stack": (
        "the recommended stack beside the best row of every cell on test seeds -> results/stack/",
        "The recommended stack on every condition (1,000 test runs per cell) beside the best row of the same cell "
        "in the curvature sweep and the best tuned baseline of the baselines table, with each target met or not, "
        "into results/stack/stack.md and .csv.", _add_stack, _stack),
    "demo": (
        "what `make demo` runs: reproduce, then closed-loop (defaults)",
        "The package's main job, what `make demo` runs: `needle-gym reproduce`, then `needle-gym closed-loop`, "
        "both with their default settings (about 7 min on 2 cores).", None, _demo),
    "bench": (
        "speed figures against outside references (the README's table)",
        "Speed figures of needle-gym against outside references run in the same process (medians of several "
        "runs). Prints the README's Markdown table with each target and whether it was met; the exit code is 1 "
        "if a target was missed.", _add_bench, _bench),
}


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand (``train`` and ``evaluate`` are listed, parsed elsewhere)."""
    from needle_gym import __version__

    parser = argparse.ArgumentParser(
        prog=PROG,
        description="needle-gym: bevel-tip needle steering under uncertainty (Lou, Zhang & Liang 2022): the "
                    "paper's reproduction, the closed-loop study, RL training and evaluation, the benchmark.",
        epilog="Run `needle-gym SUBCOMMAND --help` for the options of each. What the results mean: "
               "REPRODUCTION.md; the equations and the corrections to the paper: MODEL.md.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="SUBCOMMAND", required=True)
    for name, (short, text, add, _) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=short, description=text)
        if add is not None:
            add(p)
    for name, (_, short) in _PASSTHROUGH.items():
        sub.add_parser(name, help=short, add_help=False)
    return parser


def _passthrough(name: str, argv: list[str]) -> int:
    """``needle-gym train|evaluate|sweep ARGS``: ``needle_gym.rl.cli.<name>_main(ARGS)``, imported only now."""
    func_name = _PASSTHROUGH[name][0]
    try:
        from needle_gym.rl import cli as rl_cli
    except ImportError as err:
        print(f"{PROG} {name}: cannot import needle_gym.rl.cli ({err}); it needs the RL extra, "
              "pip install -e '.[rl]'", file=sys.stderr)
        return 2
    rc = getattr(rl_cli, func_name)(argv)
    return 0 if rc is None else int(rc)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``needle-gym`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in _PASSTHROUGH:
        return _passthrough(args[0], args[1:])
    ns = build_parser().parse_args(args)
    return SUBCOMMANDS[ns.command][3](ns)


if __name__ == "__main__":
    sys.exit(main())
