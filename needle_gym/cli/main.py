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
    needle-gym target3d     the 3-D task: each controller on each 3-D scenario and curvature ratio -> results/target3d/
    needle-gym demo         ``make demo``: reproduce, then closed-loop, both with their defaults
    needle-gym train        train an SB3 policy (needs the ``rl`` extra; options: ``needle-gym train --help``)
    needle-gym evaluate     evaluate a saved policy (needs the ``rl`` extra)
    needle-gym sweep        RL seeds / hyperparameter search on Ray Tune (``rl`` and ``distributed`` extras)
    needle-gym report       the results pages, figures and README headlines from results/ -> docs/
    needle-gym bench        the speed figures against outside references
    needle-gym compile      compile the filters' kernel into numba's cache now (after installing)

Every subcommand has ``--help``. Without the console script (not installed): ``python -m needle_gym.cli ...``.
``main(argv)`` returns the exit code, so scripts and tests can call it. Heavy modules (the studies, matplotlib,
stable-baselines3) are imported only by the subcommand that needs them.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from needle_gym.cli.arguments import PROG
from needle_gym.cli.bench import add_bench, cmd_bench
from needle_gym.cli.studies import (
    add_baselines,
    add_closed_loop,
    add_report,
    add_reproduce,
    add_stack,
    add_sweep_curvature,
    add_target3d,
    add_tune,
    add_tune_stack,
    cmd_baselines,
    cmd_closed_loop,
    cmd_report,
    cmd_reproduce,
    cmd_stack,
    cmd_sweep_curvature,
    cmd_target3d,
    cmd_tune,
    cmd_tune_stack,
)

__all__ = ["main", "build_parser", "SUBCOMMANDS"]


#: Subcommands whose options belong to another module: the rest of the command line is handed to it unparsed
#: (so ``needle-gym train --help`` prints the trainer's own options).
PASSTHROUGH = {
    "train": ("train_main", "train an RL policy with stable-baselines3 (rl extra; see train --help)"),
    "evaluate": ("evaluate_main", "evaluate a saved RL policy (rl extra; see evaluate --help)"),
    "sweep": ("sweep_main", "RL seeds / hyperparameter search on Ray Tune (rl + distributed extras; sweep --help)"),
}


def cmd_demo(a: argparse.Namespace) -> int:
    """``make demo``: ``reproduce``, then ``closed-loop``, both with their defaults."""
    parser = build_parser()
    t0 = time.perf_counter()
    rc = cmd_reproduce(parser.parse_args(["reproduce"]))
    rc |= cmd_closed_loop(parser.parse_args(["closed-loop"]))
    print(f"\nmake demo: {time.perf_counter() - t0:.0f} s. Results: results/paper/ (tables, figures, sensitivity) and "
          "results/closed_loop/; what they mean: REPRODUCTION.md; the results pages: needle-gym report.")
    return rc


def cmd_compile(a: argparse.Namespace) -> int:
    """``needle-gym compile``: each driver of the filters' kernel into numba's cache
    (:func:`needle_gym.estimation.compiled_model.warm_cache`)."""
    from needle_gym.estimation.compiled_model import DRIVERS, steps, warm_cache

    for driver in DRIVERS:
        print(f"{driver}: {warm_cache(driver):.1f} s")
    print(f"numba's cache: {steps._cache._cache_path}")
    return 0


#: name -> (one-line help, description, function adding the options or None, function running the namespace)
SUBCOMMANDS = {
    "reproduce": (
        "the paper's Tables 1-4, Figs. 2-8 and the sensitivity sweep -> results/paper/",
        "Regenerate the paper's Tables 1-4 (Markdown, CSV), Figs. 2-8 (PNG) and the sensitivity sweep into "
        "results/paper/. An interrupted run resumes from the cells it finished (--no-resume recomputes "
        "everything). What the tables mean: REPRODUCTION.md.", add_reproduce, cmd_reproduce),
    "closed-loop": (
        "each filter in the loop of feedback linearisation -> results/closed_loop/",
        "Estimation and tracking together: each filter (and the oracle, and the shipped RL policies if the rl "
        "extra is installed) in the loop of the feedback-linearising controller, on the paper's scenario and the "
        "harder ones, into results/closed_loop/.", add_closed_loop, cmd_closed_loop),
    "sweep-curvature": (
        "every filter offline and in the loop under a curvature mismatch -> results/curvature_sweep/",
        "The curvature-mismatch sweep: the true curvature is k' = r k (r = k'/k, default 0.4 0.7 1 1.5 2.4: "
        "radius of curvature 305 ... 51 mm) on paper-table3, the filters and the controller told the nominal k; "
        "every filter offline (the estimation study's protocol) and in the loop of feedback linearisation (with "
        "the nominal curvature and, where the engine offers curvature estimation, the certainty-equivalence FL), "
        "plus the scenarios curvature-unknown and noise-jump where they exist. Tables with NEES/NIS into "
        "results/curvature_sweep/ (resumable).", add_sweep_curvature, cmd_sweep_curvature),
    "tune": (
        "tune FL's gains per comparison setting on validation seeds -> needle_gym/studies/tuned_gains.json",
        "Tune feedback linearisation's gains (triple pole, distinct poles, the bounded FL's pole and rho) per "
        "comparison setting by minimising the tracking RMSE on validation seeds 5000.. only (the env's ASVD-UKF "
        "estimate); writes the packaged record needle_gym/studies/tuned_gains.json and tuned_gains.md.",
        add_tune, cmd_tune),
    "baselines": (
        "default, tuned and bounded FL, MPC and the RL policies per comparison setting on test seeds "
        "-> results/baselines/",
        "The baselines table: per comparison setting, default FL, tuned FL, the tuned bounded FL, MPC (on the "
        "first 200 runs) and the shipped RL policies of the setting's u_max, on test seeds 0 .. runs - 1, all "
        "fed the env's ASVD-UKF: tracking RMSE, per-run 95 % interval, terminations, final |e|, into "
        "results/baselines/baselines.md and .csv.", add_baselines, cmd_baselines),
    "tune-stack": (
        "tune the recommended stack's one gain set over every condition (validation seeds) "
        "-> needle_gym/recommended_gains.json",
        "Tune the recommended stack (needle_gym.recommended: robust-ukf with the curvature state, the scheduled "
        "curvature-limit-aware FL) jointly over every scenario and curvature ratio on validation seeds 5000.. "
        "(objective: the worst cell's final error over its target, RMSE over 1.1x the tuned baselines', plus one "
        "per failed run); writes the packaged record needle_gym/recommended_gains.json and its table.",
        add_tune_stack, cmd_tune_stack),
    "stack": (
        "the recommended stack beside the best row of every cell on test seeds -> results/stack/",
        "The recommended stack on every condition (1,000 test runs per cell) beside the best row of the same cell "
        "in the curvature sweep and the best tuned baseline of the baselines table, with each target met or not, "
        "into results/stack/stack.md and .csv.", add_stack, cmd_stack),
    "target3d": (
        "the 3-D task: every controller on every 3-D scenario and curvature ratio -> results/target3d/",
        "The 3-D targeting study (NeedleTarget3D-v0): the straight insertion, the aim-and-spin law (obstacle-blind), "
        "the law with the arc planner (with and without the curvature state), with the RRT (curvature state), the "
        "planner on the true state and the MPC (3 scenarios), on every 3-D scenario and, on 'obstacles', "
        "curvature ratios the controllers are not told; success, obstacle "
        "hits, targeting error, path length, estimation error, into results/target3d/target3d.md and .csv "
        "(resumable; --ray for Ray tasks).", add_target3d, cmd_target3d),
    "demo": (
        "what `make demo` runs: reproduce, then closed-loop (defaults)",
        "The package's main job, what `make demo` runs: `needle-gym reproduce`, then `needle-gym closed-loop`, "
        "both with their default settings (about 20 min on 2 cores: 1,108 s measured).", None, cmd_demo),
    "compile": (
        "compile the filters' kernel into numba's cache now",
        "Compile the filters' kernel (numba) into numba's disk cache now, as its first use would: run it once after "
        "installing (or in a container build) so that the first env step in estimate mode does not pay for it "
        "(about 30 s on 2 cores; a kernel already in the cache loads in a fraction of a second). The cache is "
        "numba's: beside the package, or where its folder is read-only in the user's cache directory, or in "
        "NUMBA_CACHE_DIR.", None, cmd_compile),
    "report": (
        "the results pages, the README's figures and headlines from results/ -> docs/results/, docs/figures/",
        "Write the documentation's results pages (docs/results/) from what the studies wrote in results/, each "
        "headed by the commit, machine and date of its run; copy the demo's figures the README shows into "
        "docs/figures/; rewrite the README's headline block from those pages. A page whose results are absent "
        "is left as it is.", add_report, cmd_report),
    "bench": (
        "speed figures against outside references (the benchmarks page)",
        "Speed figures of needle-gym against outside references run in the same process (medians of several "
        "runs). Prints a Markdown table with each target and whether it was met (--json FILE keeps the rows for "
        "needle-gym report's benchmarks page); the exit code is 1 if a target was missed.", add_bench, cmd_bench),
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
    for name, (_, short) in PASSTHROUGH.items():
        sub.add_parser(name, help=short, add_help=False)
    return parser


def _passthrough(name: str, argv: list[str]) -> int:
    """``needle-gym train|evaluate|sweep ARGS``: ``needle_gym.rl.cli.<name>_main(ARGS)``, imported only now."""
    func_name = PASSTHROUGH[name][0]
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
    if args and args[0] in PASSTHROUGH:
        return _passthrough(args[0], args[1:])
    ns = build_parser().parse_args(args)
    return SUBCOMMANDS[ns.command][3](ns)
