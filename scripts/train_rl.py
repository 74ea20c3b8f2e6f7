"""Train an RL policy on NeedleSteering-v0 (``--help``); the same as ``needle-gym train``: needle_gym.rl.cli."""
from needle_gym.rl.cli import train_main

raise SystemExit(train_main())
