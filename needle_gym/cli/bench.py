"""``needle-gym bench``: the speed figures against outside references, one table, exit code 1 if a target is
missed."""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform

from needle_gym.cli.arguments import add_progress_options, positive_int, show_progress

__all__ = ["add_bench", "bench_sections", "cmd_bench"]


def add_bench(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repeats", type=positive_int(1), default=5, help="timed runs per figure (median reported)")
    p.add_argument("--quick", action="store_true", help="fewer steps per run (a smoke run, noisier)")
    p.add_argument("--json", help="also write the rows to this JSON file")
    add_progress_options(p)


def bench_sections():
    from needle_gym.bench import env as env_bench
    from needle_gym.bench import filters as filter_bench
    from needle_gym.bench import mpc as mpc_bench
    from needle_gym.bench import startup as startup_bench
    from needle_gym.bench import studies as study_bench
    from needle_gym.bench import target3d as target3d_bench

    yield "startup", startup_bench.run
    yield "environment", env_bench.run
    yield "target3d", target3d_bench.run
    yield "filters", filter_bench.run
    yield "mpc", mpc_bench.run  # against IPOPT (CasADi)
    yield "studies", study_bench.run  # Ray inside a loopback-only namespace; its rows say so if skipped
    try:  # the RL extra (stable-baselines3, torch)
        from needle_gym.bench import sb3_vec_env as rl_bench
    except ImportError as err:
        print(f"(rl section skipped: {err})")
        return
    yield "rl", rl_bench.run


def cmd_bench(a: argparse.Namespace) -> int:
    from needle_gym.studies.executor import progress_bar
    from needle_gym.studies.report import BENCH_HEAD, bench_line
    from needle_gym.studies.store import provenance

    stamp = f"{datetime.date.today()}, {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    print(f"# needle-gym benchmark ({stamp})\n")
    print("\n".join(BENCH_HEAD))
    rows = []
    bar = progress_bar(show_progress(a), unit="section", leave=False)  # sections done (rl: with the rl extra)
    for section, run in bench_sections():
        if bar is not None:
            bar.set_description(section)
        kwargs = {"repeats": a.repeats}
        if "quick" in run.__code__.co_varnames:
            kwargs["quick"] = a.quick
        for row in run(**kwargs):
            row["section"] = section
            rows.append(row)
            print(bench_line(row), flush=True)
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    if a.json:
        tmp = a.json + ".tmp"
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(tmp, "w") as f:
            json.dump({"machine": stamp, "provenance": provenance().strip(), "repeats": a.repeats, "rows": rows}, f,
                      indent=1, default=float)
        os.replace(tmp, a.json)
    return 0 if all(r.get("ok", True) for r in rows) else 1
