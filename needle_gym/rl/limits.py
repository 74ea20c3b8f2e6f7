"""Where feedback linearisation is limited, and how the policies trained on the ASVD-UKF estimate do there.

Feedback linearisation (corrected eq. 13) inverts ``dz3/dt = -k^2 z2 + k cos(beta) cos(gamma) u``, with
``z3 = k cos(beta) sin(gamma)``. Its linear outer loop asks for a ``z3`` proportional to the error, but
``|z3| <= k cos(beta)``: the needle cannot turn faster than its curvature. From a start several mm off the
reference the demand exceeds what the needle can give, the loop drives the bevel angle ``gamma`` towards
90 deg to get it, and there the input gain ``k cos(beta) cos(gamma)`` vanishes (the law's singularity): the
guard clamps it, ``gamma`` overshoots and the run ends at the angle limit (80 deg). From ``x0 = -6 mm`` (the
paper's start is -3 mm) FL fed the true state reaches ``gamma = 80 deg`` after 3.3 s.

Three comparisons against FL at its DEFAULT gains (both controllers fed the same ASVD-UKF in the env, the same
seeds). They show where untuned FL fails, not what RL is good for: tuned FL, the curvature-limit-aware
:class:`needle_gym.controllers.BoundedFeedbackLinearization` and :class:`needle_gym.controllers.MPC` beat every shipped
policy on every setting but one, wide-start, where the shipped wide-start policy (one training seed of three; the three
on average do not) beats the tuned FL (``needle-gym baselines``, :mod:`needle_gym.studies.baselines`; the baselines
results page).

* :func:`compare_start_states`: the policy trained on ``wide-start`` (the paper's Table 3 uncertainty with
  ``x0 ~ N(-3, 1.5^2) mm``) and the one trained on paper-table3 (from the paper's start only) against FL, on
  that scenario and from fixed starts ``x0 = -3 .. -6 mm``;
* :func:`compare_saturation`: the policy trained on the estimate with ``u_max = 0.01 rad/s`` against FL saturated
  there (FL's outer loop then asks for up to 0.043 rad/s from s0 and overshoots);
* :func:`compare_near_singularity`: the paper-table3 policy against FL from large initial bevel angles.

    python -m needle_gym.rl.limits [runs]
"""

from __future__ import annotations

import math
import sys

__all__ = ["compare_start_states", "compare_saturation", "compare_near_singularity", "WIDE_START_POLICY",
           "UMAX_POLICY"]

#: The shipped policy trained on the ``wide-start`` scenario (controllers/policies/).
WIDE_START_POLICY = "sac_estimate_wide-start"
#: The shipped policy trained on the estimate with u_max = 0.01 rad/s, where FL saturates (controllers/policies/).
UMAX_POLICY = "sac_estimate_umax0.01_paper-table3"


def _controllers(policy_stem: str, label: str = "RL (SAC) + asvd-ukf", also: tuple = ()) -> tuple[list, float]:
    """``([(name, controller), ...], u_max)``: FL at the policy's ``u_max``, the policy, then the policies ``also``
    (``(label, stem)`` pairs, which must share that ``u_max``), each loaded once."""
    from needle_gym.controllers.policy import PolicyController
    from needle_gym.rl.shipped import shipped_path
    from needle_gym.studies.evaluate import fl_controller

    pol = PolicyController.load(shipped_path(policy_stem), obs_mode="estimate")
    ctrls = [("FL + asvd-ukf", fl_controller(pol.u_max)), (label, pol)]
    for lab, stem in also:
        other = PolicyController.load(shipped_path(stem), obs_mode="estimate")
        if other.u_max != pol.u_max:
            raise ValueError(f"{stem} was trained with u_max={other.u_max}, {policy_stem} with {pol.u_max}: "
                             "compare policies of one u_max")
        ctrls.append((lab, other))
    return ctrls, pol.u_max


def _evaluate(ctrls: list, u_max: float, scenario, n_runs: int, seed: int) -> list[dict]:
    """:func:`~needle_gym.studies.evaluate.evaluate_controller` of each controller, all fed the env's ASVD-UKF, on the
    same seeds."""
    from needle_gym.studies.evaluate import evaluate_controller

    rows = []
    for name, ctrl in ctrls:
        r = evaluate_controller(ctrl, n_runs=n_runs, seed=seed, scenario=scenario, obs_mode="estimate",
                                filter="asvd-ukf", u_max=u_max)
        rows.append(dict(controller=name, **{k: r[k] for k in ("rmse_mm", "run_rmse_mean_mm", "run_rmse_ci95_mm",
                                                                "terminated", "final_abs_err_mm", "n_runs")}))
    return rows


def compare_start_states(n_runs: int = 1000, starts_mm=(-3.0, -4.0, -5.0, -6.0), seed: int = 0,
                         policy_stem: str = WIDE_START_POLICY,
                         also=(("RL (SAC, trained on paper-table3) + asvd-ukf", "sac_estimate_paper-table3"),)
                         ) -> list[dict]:
    """FL and the ``wide-start`` policy (and the paper-table3 policy, ``also``: trained from the paper's start
    only) on the ``wide-start`` scenario, then from each fixed start ``x0`` in
    ``starts_mm`` (the paper's angles; the scenario's start moved there, so the filter's prior mean is the true
    start, as on the paper's scenario), over ``n_runs`` seeds. Metrics of
    :func:`~needle_gym.studies.evaluate.evaluate_controller`: a terminated run is charged ``x_limit`` = 15 mm for
    its remaining periods."""
    from needle_gym.plant.scenarios import get_scenario

    wide = get_scenario("wide-start")
    cases = [("wide-start (x0 ~ N(-3, 1.5^2) mm)", wide)]
    for x0 in starts_mm:
        cases.append((f"x0 = {x0:g} mm", wide.with_(name=f"wide-start, x0 = {x0:g} mm", start=(x0, *wide.start[1:]),
                                                    start_std=(0.0, 0.0, 0.0))))
    ctrls, u_max = _controllers(policy_stem, "RL (SAC, trained on wide-start) + asvd-ukf", also)
    return [dict(start=label, **r) for label, sc in cases for r in _evaluate(ctrls, u_max, sc, n_runs, seed)]


def compare_saturation(n_runs: int = 1000, seed: int = 0, policy_stem: str = UMAX_POLICY) -> list[dict]:
    """FL saturated at the policy's ``u_max`` (0.01 rad/s; from s0 FL asks for up to 0.043 rad/s) and the policy
    trained on the ASVD-UKF estimate at that ``u_max``, on paper-table3, both fed the same filter."""
    ctrls, u_max = _controllers(policy_stem)
    return [dict(setting=f"paper-table3, u_max = {u_max:g} rad/s", **r)
            for r in _evaluate(ctrls, u_max, "paper-table3", n_runs, seed)]


def compare_near_singularity(n_runs: int = 100, gammas_deg=(15.0, 60.0, 75.0), seed: int = 0,
                             policy_stem: str = "sac_estimate_paper-table3") -> list[dict]:
    """FL and the paper-table3 estimate policy from ``[-3 mm, 4 deg, gamma0]`` on paper-table3."""
    from needle_gym.plant.scenarios import get_scenario

    base = get_scenario("paper-table3")
    ctrls, u_max = _controllers(policy_stem)
    rows = []
    for g in gammas_deg:
        sc = base.with_(name=f"paper-table3, gamma0 = {g:g} deg",
                        start=(base.start[0], base.start[1], math.radians(g)))
        rows += [dict(gamma0_deg=g, **r) for r in _evaluate(ctrls, u_max, sc, n_runs, seed)]
    return rows


def _table(rows: list[dict], key: str, head: str) -> str:
    lines = [f"| {head} | controller | tracking RMSE (mm) | per-run RMSE (mm, 95 % CI) | terminated | "
             "final |e| (mm) |", "|---|---|---|---|---|---|"]
    for r in rows:
        label = f"{r[key]:g}" if isinstance(r[key], float) else str(r[key])
        lines.append(f"| {label} | {r['controller']} | {r['rmse_mm']:.4f} | {r['run_rmse_mean_mm']:.4f} +/- "
                     f"{r['run_rmse_ci95_mm']:.4f} | {r['terminated']}/{r['n_runs']} | {r['final_abs_err_mm']:.4f} |")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    print(_table(compare_start_states(runs), "start", "start"))
    print()
    print(_table(compare_saturation(runs), "setting", "setting"))
    print()
    print(_table(compare_near_singularity(runs), "gamma0_deg", "gamma0 (deg)"))
