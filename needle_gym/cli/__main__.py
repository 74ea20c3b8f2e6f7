"""``python -m needle_gym.cli ...``: the ``needle-gym`` command without the console script."""

import sys

from needle_gym.cli.main import main

sys.exit(main())
