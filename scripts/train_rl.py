"""`needle-gym train` under its old name, kept because the shipped policies' records name it in their training
command (``controllers/policies/*.json``): ``python scripts/train_rl.py [OPTIONS]`` warns and runs ``needle-gym train``.
Options: ``needle-gym train --help``; the code is in :mod:`needle_gym.rl.cli`."""

import sys
import warnings

from needle_gym.rl.cli import train_main

if __name__ == "__main__":
    warnings.warn("scripts/train_rl.py is the old name of `needle-gym train` (kept for the commands the shipped "
                  "policies record); use `needle-gym train`", FutureWarning, stacklevel=1)
    sys.exit(train_main())
