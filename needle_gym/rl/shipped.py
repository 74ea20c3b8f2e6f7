"""The shipped policies (``controllers/policies/``, package data) as rows of the closed-loop study
(``needle_gym.studies.closed_loop``).

    from needle_gym.rl.shipped import closed_loop_rows
    from needle_gym.studies.closed_loop import run_closed_loop_study
    run_closed_loop_study(extra_rows=closed_loop_rows())

Each row is ``name: (controller, filter or None, env_kwargs)``. The controller is a
:class:`needle_gym.controllers.policy.PolicyController`; the study's rollout calls ``controller.reset(n_runs)``, then
once per control period ``controller(states, t)`` with the row filter's estimate (or the true state when the filter is
None), or ``controller.act(obs)`` for a measurement policy (``uses_observations``), and builds its env from
``controller.env_kwargs`` (``u_max`` and the like; never the scenario) merged with the row's ``env_kwargs``. The adapter
holds each action for the policy's ``action_repeat`` periods itself.

Only the policies for the study's own setting (u_max 0.5 rad/s, the rows of feedback linearisation it is compared
with) are rows; the two u_max 0.01 policies are not (their FL comparisons: ``controllers/policies/README.md`` and
:func:`needle_gym.rl.limits.compare_saturation`).
Importing this module does not load anything; :func:`closed_loop_rows` loads the models (stable-baselines3).
"""

from __future__ import annotations

import os

from needle_gym.controllers.policy_file import SHIPPED_DIR

__all__ = ["POLICIES_DIR", "SHIPPED", "BASELINE_POLICIES", "closed_loop_rows", "baseline_rows", "shipped_path"]

#: the shipped policies' folder (package data; its one home: :mod:`needle_gym.controllers.policy_file`)
POLICIES_DIR = SHIPPED_DIR

#: row name -> (policy file stem in POLICIES_DIR, filter feeding it or None for the true state, required)
SHIPPED = {
    "RL (SAC) on asvd-ukf estimate": ("sac_estimate_paper-table3", "asvd-ukf", True),
    "RL (SAC, trained on wide-start) on asvd-ukf estimate": ("sac_estimate_wide-start", "asvd-ukf", True),
    "RL (SAC) on true state": ("sac_state_paper-table3", None, True),
    "RL (SAC) on measurements": ("sac_measurement_paper-table3", None, True),
}


#: row name -> policy file stem of the shipped policies trained on the ASVD-UKF estimate, the baselines table's RL
#: rows (on every comparison setting with the policy's u_max)
BASELINE_POLICIES = {
    "RL: sac_estimate_paper-table3": "sac_estimate_paper-table3",
    "RL: sac_estimate_wide-start": "sac_estimate_wide-start",
    "RL: sac_estimate_umax0.01_paper-table3": "sac_estimate_umax0.01_paper-table3",
}


def baseline_rows(policies_dir: str | None = None) -> dict:
    """``{name: callable(setting) -> PolicyController or None}`` for
    :func:`~needle_gym.studies.baselines.run_baselines`: each policy of :data:`BASELINE_POLICIES` on the settings
    whose ``u_max`` it was trained with (None elsewhere: the row is left out there). Loads each model once."""
    from needle_gym.controllers.policy import PolicyController

    loaded = {name: PolicyController.load(shipped_path(stem, policies_dir), obs_mode="estimate")
              for name, stem in BASELINE_POLICIES.items()}
    return {name: (lambda s, p=pol: p if p.u_max == s.u_max else None) for name, pol in loaded.items()}


def shipped_path(stem: str, policies_dir: str | None = None) -> str:
    """``POLICIES_DIR/<stem>.zip`` (the model file, :func:`needle_gym.controllers.policy_file.policy_paths`)."""
    from needle_gym.controllers.policy_file import policy_paths

    return policy_paths(os.path.join(policies_dir or POLICIES_DIR, stem))[0]


def closed_loop_rows(policies_dir: str | None = None) -> dict:
    """``{name: (PolicyController, filter or None, env_kwargs)}`` for the shipped policies.

    Every policy of :data:`SHIPPED` marked required must be there (``ValueError`` otherwise; all are).
    """
    from needle_gym.controllers.policy import PolicyController

    rows = {}
    for name, (stem, filt, required) in SHIPPED.items():
        path = shipped_path(stem, policies_dir)
        if not os.path.exists(path):
            if required:
                raise ValueError(f"shipped policy for row {name!r} is missing: {path}")
            continue
        want = "measurement" if "measurements" in name else ("estimate" if filt else "state")
        ctrl = PolicyController.load(path, obs_mode=want)
        rows[name] = (ctrl, filt, {})
    return rows
