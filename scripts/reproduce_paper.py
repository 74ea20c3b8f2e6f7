"""`needle-gym reproduce` under its old name: ``python scripts/reproduce_paper.py [OPTIONS]`` (needs the package
installed, e.g. ``make venv``). Options: ``needle-gym reproduce --help``; the code is in :mod:`needle_gym.cli`."""

import sys

from needle_gym.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", *sys.argv[1:]]))
