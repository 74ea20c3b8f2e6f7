"""`needle-gym closed-loop` under its old name: ``python scripts/closed_loop.py [OPTIONS]`` (needs the package
installed, e.g. ``make venv``). Options: ``needle-gym closed-loop --help``; the code is in :mod:`needle_gym.cli`."""

import sys

from needle_gym.cli import main

if __name__ == "__main__":
    sys.exit(main(["closed-loop", *sys.argv[1:]]))
