"""`make demo`: the package's main job — reproduce the paper, then the closed-loop study (default settings)."""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))

import closed_loop  # noqa: E402
import reproduce_paper  # noqa: E402


def main() -> int:
    t0 = time.perf_counter()
    rc = reproduce_paper.main([])
    rc |= closed_loop.main([])
    print(f"\nmake demo: {time.perf_counter() - t0:.0f} s. Results: results/paper/ (tables, figures, sensitivity) and "
          "results/closed_loop/; what they mean: REPRODUCTION.md and README.md.")
    return rc


if __name__ == "__main__":
    sys.exit(main())
