"""What the subcommands share: the program name, argparse types that name the bad value, the study options, the
executor of ``--ray`` and the running of a study or a tuning with its errors as exit codes."""

from __future__ import annotations

import argparse
import sys
import time

__all__ = ["PROG", "positive_int", "positive_number", "max_time", "add_study_options", "add_progress_options",
           "show_progress", "executor_of", "run_study",
           "tuning_command", "policy_rows"]


PROG = "needle-gym"


def positive_int(minimum: int):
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


def positive_number(expected: str, bound: str):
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


max_time = positive_number("a time in s > 0", "a finite time > 0 s")


def add_study_options(p: argparse.ArgumentParser, out: str, figures: bool = True) -> None:
    """The options the studies share (after their own ``--runs``); ``--no-figures`` if they draw ``figures``."""
    p.add_argument("--seed", type=int, default=0, help="run i uses seed + i")
    p.add_argument("--out", default=out, help=f"output folder (default {out})")
    p.add_argument("--no-resume", action="store_true", help="recompute every cell (default: reuse finished ones)")
    if figures:
        p.add_argument("--no-figures", action="store_true", help="tables only, no PNG figures")
    add_progress_options(p)
    p.add_argument("--max-time", type=max_time, default=None,
                   help="shorten every episode to this many seconds (a smoke run; default: the scenarios' 100 s)")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="compute the cells as Ray tasks (distributed extra): on the cluster at ADDRESS (HEAD:PORT), "
                        "or without ADDRESS on a local Ray started here; same results as without --ray")
    p.add_argument("--ray-cpus", type=positive_int(1), default=None,
                   help="CPUs of the local Ray started by --ray without ADDRESS (default: all)")


def add_progress_options(p: argparse.ArgumentParser) -> None:
    """``--progress`` / ``--quiet``: bars on stderr always / never; neither: bars when stderr is a terminal."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--progress", dest="progress", action="store_true", default=None,
                   help="progress bars on stderr even when it is not a terminal")
    g.add_argument("--quiet", dest="progress", action="store_false",
                   help="no progress bars (default: bars when stderr is a terminal)")


def show_progress(a: argparse.Namespace) -> bool:
    """Whether to draw progress bars: ``--progress`` / ``--quiet`` if given, else whether stderr is a terminal."""
    return sys.stderr.isatty() if a.progress is None else a.progress


def executor_of(a: argparse.Namespace):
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


def run_study(name: str, a: argparse.Namespace, run):
    """``run(executor)`` on the executor of ``--ray``; a failed cell is reported, exit code 1."""
    from needle_gym.studies.executor import CellsFailed

    executor, error = executor_of(a)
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


def tuning_command(name: str, run, table, record: str, table_path: str) -> int:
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


def policy_rows(kind: str = "closed_loop_rows") -> dict:
    """Rows for the shipped RL policies (``needle_gym.rl.shipped.closed_loop_rows`` or ``baseline_rows``), if they
    and the RL extra are there."""
    try:
        from needle_gym.rl import shipped
    except ImportError:  # no rl extra
        return {}
    return getattr(shipped, kind)()
