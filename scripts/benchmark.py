"""Speed figures of needle-gym against outside references run in the same process (medians of several runs).

    python scripts/benchmark.py [--repeats 5] [--quick] [--json results/benchmark.json]

Prints a Markdown table (the one in the README) with each target and whether it was met.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from needle_gym.bench import env as env_bench  # noqa: E402


def _sections():
    from needle_gym.bench import filters as filter_bench

    yield "environment", env_bench.run
    yield "filters", filter_bench.run
    try:  # the RL extra (stable-baselines3, torch)
        from needle_gym.rl import bench as rl_bench
    except ImportError as err:
        print(f"(rl section skipped: {err})")
        return
    yield "rl", rl_bench.run


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=5, help="timed runs per figure (median reported)")
    p.add_argument("--quick", action="store_true", help="fewer steps per run (a smoke run, noisier)")
    p.add_argument("--json", help="also write the rows to this JSON file")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    stamp = f"{datetime.date.today()}, {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    print(f"# needle-gym benchmark ({stamp})\n")
    print("| section | figure | value | unit | ratio | target | met |")
    print("|---|---|---:|---|---:|---|---|")
    rows = []
    for section, run in _sections():
        kwargs = {"repeats": args.repeats}
        if "quick" in run.__code__.co_varnames:
            kwargs["quick"] = args.quick
        for row in run(**kwargs):
            row["section"] = section
            rows.append(row)
            ratio = f"{row['ratio']:.3g}" if "ratio" in row else ""
            met = {True: "yes", False: "NO"}.get(row.get("ok"), "-")
            print(f"| {section} | {row['name']} | {row['value']:,.4g} | {row['unit']} | {ratio} | "
                  f"{row.get('target', '-')} | {met} |", flush=True)
    if args.json:
        tmp = args.json + ".tmp"
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(tmp, "w") as f:
            json.dump({"machine": stamp, "rows": rows}, f, indent=1, default=float)
        os.replace(tmp, args.json)
    return 0 if all(r.get("ok", True) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
