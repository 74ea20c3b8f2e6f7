"""`needle-gym train` under its old name: ``python scripts/train_rl.py [OPTIONS]`` (needs the package installed,
e.g. ``make venv``). Options: ``needle-gym train --help``; the code is in :mod:`needle_gym.rl.cli`."""

import sys

from needle_gym.rl.cli import train_main

if __name__ == "__main__":
    sys.exit(train_main())
