"""Controllers planted in a study by the Ray tests (tests/studies/test_ray.py): feedback linearisation that kills
its own worker process the first time it runs, and one that always raises. The workers import this module
(the tests put tests/ on their PYTHONPATH); in the test process they behave as described too."""

from __future__ import annotations

import os
import signal

from needle_gym.controllers import FeedbackLinearization

__all__ = ["KillOnce", "AlwaysFails"]


class KillOnce(FeedbackLinearization):
    """FL, except that the first call anywhere (no file ``marker`` yet) writes its pid there and SIGKILLs its
    own process: a worker dying in the middle of a cell."""

    def __init__(self, marker: str):
        super().__init__()
        self.marker = marker

    def __call__(self, states, t=0.0, curvature=None):
        if not os.path.exists(self.marker):
            with open(self.marker, "w") as f:
                f.write(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        return super().__call__(states, t, curvature)

    def __repr__(self) -> str:  # the cell's key: the same in every process
        return "KillOnce(FL)"


class AlwaysFails(FeedbackLinearization):
    """Raises ``ValueError`` on every call, after appending a line to the file ``attempts`` (one per try)."""

    def __init__(self, attempts: str):
        super().__init__()
        self.attempts = attempts

    def __call__(self, states, t=0.0, curvature=None):
        with open(self.attempts, "a") as f:
            f.write(f"{os.getpid()}\n")
        raise ValueError("planted failure of AlwaysFails")

    def __repr__(self) -> str:
        return "AlwaysFails(FL)"
