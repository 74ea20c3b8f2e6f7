"""Soak runs and the vector env's memory per env (:mod:`needle_gym.bench.soak`): one JSON line per result.

``python scripts/soak.py`` runs 10^6 single-env steps and 10^4 autoreset episodes of a 1024-env vector env (episodes
of ``--max-time`` s) in state and estimate mode, then memory and throughput at 4,096 and 65,536 envs (the
throughput also over ``--block-steps`` steps with episode ends and draw refills). Smaller runs:
``--single-steps``, ``--vector-episodes``, ``--sizes``, ``--modes``; ``--lean-draws auto on off`` measures the
vector env with each choice of its ``lean_draws`` keyword (default: ``auto`` only). ``--table F ...`` prints the
memory results of earlier runs (their JSON lines in files ``F``) as a Markdown table, and runs nothing.
"""

import argparse
import json

from needle_gym.bench.soak import run, size_table

_LEAN = {"auto": None, "on": True, "off": False}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--single-steps", type=int, default=10**6)
    p.add_argument("--vector-episodes", type=int, default=10**4)
    p.add_argument("--vector-envs", type=int, default=1024)
    p.add_argument("--max-time", type=float, default=5.0, help="episode length of the vector soak, s")
    p.add_argument("--sizes", type=int, nargs="*", default=[4096, 65536])
    p.add_argument("--modes", nargs="+", default=["state", "estimate"])
    p.add_argument("--block-steps", type=int, default=256, help="steps of the throughput run with refills, 0: none")
    p.add_argument("--lean-draws", nargs="+", choices=sorted(_LEAN), default=["auto"])
    p.add_argument("--table", nargs="+", metavar="FILE", help="print the table of these JSON-line files, run nothing")
    a = p.parse_args(argv)
    if a.block_steps < 0:
        p.error(f"--block-steps must be >= 0 (0: no such run), got {a.block_steps}")
    if a.table:
        results = []
        for name in a.table:
            with open(name) as f:
                results += [json.loads(line) for line in f if line.strip()]
        print(size_table(results))
        return
    run(a.single_steps, a.vector_episodes, a.vector_envs, a.max_time, tuple(a.sizes), tuple(a.modes),
        block_steps=a.block_steps, lean_draws=tuple(_LEAN[v] for v in a.lean_draws))


if __name__ == "__main__":
    main()
