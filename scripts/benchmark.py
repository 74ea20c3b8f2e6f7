"""`needle-gym bench` under its old name: ``python scripts/benchmark.py [OPTIONS]`` (needs the package installed,
e.g. ``make venv``). Options: ``needle-gym bench --help``; the code is in :mod:`needle_gym.cli`."""

import sys

from needle_gym.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
