"""`needle-gym demo` (what `make demo` runs) under its old name: ``python scripts/demo.py`` (needs the package
installed, e.g. ``make venv``); the code is in :mod:`needle_gym.cli`."""

import sys

from needle_gym.cli import main

if __name__ == "__main__":
    sys.exit(main(["demo", *sys.argv[1:]]))
