"""Where feedback linearisation is limited: the shipped estimate policy against FL, both on the ASVD-UKF.

Feedback linearisation divides by ``k cos(beta) cos(gamma)`` (corrected eq. 13); near ``|gamma| = 90 deg`` the
denominator shrinks, the guard clamps it and the outer loop's demand is met only approximately. From start
states with a large bevel angle gamma0 the comparison below shows how each controller copes.

    python -m needle_gym.rl.limits [runs]
"""

from __future__ import annotations

import math
import sys

__all__ = ["compare_near_singularity"]


def compare_near_singularity(n_runs: int = 100, gammas_deg=(15.0, 60.0, 75.0), seed: int = 0) -> list[dict]:
    """Tracking RMSE / final error / failure rate of FL and the shipped estimate policy from ``[-3 mm, 4 deg,
    gamma0]`` on paper-table3 (ASVD-UKF in the loop of both), ``n_runs`` seeds."""
    from controllers import FeedbackLinearization
    from controllers.policy import PolicyController

    from ..scenarios import get_scenario
    from ..studies.closed_loop import closed_loop_cell
    from .shipped import shipped_path

    pol = PolicyController.load(shipped_path("sac_estimate_paper-table3"), obs_mode="estimate")
    base = get_scenario("paper-table3")
    rows = []
    for g in gammas_deg:
        sc = base.with_(name=f"paper-table3, gamma0 = {g:g} deg",
                        start=(base.start[0], base.start[1], math.radians(g)))
        for name, ctrl in (("FL + asvd-ukf", FeedbackLinearization()), ("RL (SAC) + asvd-ukf", pol)):
            s, _ = closed_loop_cell(ctrl, sc, "asvd-ukf", n_runs, seed)
            rows.append(dict(gamma0_deg=g, controller=name, track_rmse=s["track_rmse"],
                             track_final=s["track_final"], failure_rate=s["failure_rate"]))
    return rows


if __name__ == "__main__":  # pragma: no cover
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    print("| gamma0 (deg) | controller | track RMSE (mm) | final |e| (mm) | failure rate |")
    print("|---|---|---|---|---|")
    for r in compare_near_singularity(runs):
        print(f"| {r['gamma0_deg']:g} | {r['controller']} | {r['track_rmse']:.4f} | {r['track_final']:.4f} | "
              f"{r['failure_rate']:.3f} |")
