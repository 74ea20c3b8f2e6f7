"""MPC on the comparison settings: evaluation beside default FL, tuning on validation seeds, solver timing.

* :func:`evaluate_mpc` runs :class:`needle_gym.controllers.MPC` (fed the env's ASVD-UKF estimate, ``u_max`` of the
  setting)
  and default FL on the same seeds of each setting (:mod:`needle_gym.studies.settings`), timing each.
* :func:`tune_mpc` scores candidate weights on validation seeds (:data:`needle_gym.seeds.VALIDATION`) only.
* :func:`time_solvers` times one solve of python-control's ``control.optimal.solve_ocp`` and of the MPC's
  batched adjoint L-BFGS-B on the same problem (the measured choice in the MPC docstring).
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["SETTING_TUNING", "mpc_for_setting", "evaluate_mpc", "check_validation_runs", "tune_mpc", "time_solvers"]

#: Per-setting departures from ``needle_gym.controllers.MPC_DEFAULTS``, chosen with :func:`tune_mpc` on validation seeds
#: 5000..5029 (30 runs): at u_max = 0.01 rad/s gamma turns at most 0.3 rad in the default 30 s horizon; of the
#: default, 30 moves of 2 s and 60 moves of 1 s (both a 60 s horizon), the last had the lowest validation RMSE.
#: Chosen with the L-BFGS-B solver (then the default), and checked again with ``solver="ipopt"`` (``tune_mpc``, the
#: three candidates on every setting, the same 30 validation runs): at u_max = 0.01 the RMSE is 1.995 / 1.777 /
#: 1.766 mm, the same order; on the other settings the three are within 1 % of each other, the default no worse than
#: 60 moves. Checked again at the IPOPT weights of :mod:`needle_gym.studies.mpc_tuning` (the default solver, 45 deg;
#: ``tune_mpc`` on the same 30 validation runs): 1.995 / 1.766 / 1.777 mm, 60 moves of 1 s still the lowest.
SETTING_TUNING = {"u_max = 0.01": dict(n_moves=60)}


def mpc_for_setting(setting_name: str, u_max: float | None = None):
    """``needle_gym.controllers.MPC`` with :data:`SETTING_TUNING` of ``setting_name`` (a comparison setting) at
    ``u_max``
    (default: the setting's)."""
    from needle_gym.controllers import MPC
    from needle_gym.studies.settings import get_setting

    st = get_setting(setting_name)
    return MPC(u_max=st.u_max if u_max is None else u_max, **SETTING_TUNING.get(st.name, {}))


def _settings(settings):
    from needle_gym.studies.settings import SETTINGS, get_setting

    if settings is None:
        return list(SETTINGS.values())
    return [get_setting(s) if isinstance(s, str) else s for s in settings]


def evaluate_mpc(settings=None, n_runs: int = 200, seed: int = 0, *, with_fl: bool = True, tuning=None,
                 filter: str | None = None, **mpc_kwargs) -> dict:
    """``{setting name: {"mpc": metrics, "fl": metrics}}`` of ``evaluate_controller`` (obs_mode="estimate"),
    plus ``total_wall_s`` and ``cpu_s`` (process CPU time) per controller. ``settings``: names or
    :class:`~needle_gym.studies.settings.Setting` objects, default all; ``mpc_kwargs`` go to ``MPC``, after
    ``tuning[setting name]`` (``tuning="validated"``: :data:`SETTING_TUNING`; default None: none). ``filter``:
    the env's filter preset instead of the settings' (:data:`~needle_gym.studies.settings.FILTER`), e.g.
    ``"robust-ukf"`` to tell an estimate's failure from the controller's."""
    from needle_gym import filters

    if filter is not None and filter not in filters.list_filters():
        raise ValueError(f"filter must be None or one of {filters.list_filters()}, got filter={filter!r}")
    if isinstance(tuning, str):
        if tuning != "validated":
            raise ValueError(f"tuning must be None, 'validated' or a dict per setting name, got tuning={tuning!r}")
        tuning = SETTING_TUNING
    from needle_gym.controllers import MPC
    from needle_gym.studies.evaluate import evaluate_controller, fl_controller

    out = {}
    for st in _settings(settings):
        row = {}
        ctrls = {"mpc": MPC(u_max=st.u_max, **{**(tuning or {}).get(st.name, {}), **mpc_kwargs})}
        if with_fl:
            ctrls["fl"] = fl_controller(st.u_max)
        env = {**st.env(), **({"filter": filter} if filter else {})}
        for name, c in ctrls.items():
            t0, c0 = time.perf_counter(), time.process_time()
            m = evaluate_controller(c, n_runs=n_runs, seed=seed, **env)
            m["total_wall_s"] = round(time.perf_counter() - t0, 2)
            m["cpu_s"] = round(time.process_time() - c0, 2)  # this process's CPU time: the figure on a shared machine
            row[name] = m
        out[st.name] = row
    return out


def check_validation_runs(seed: int, n_runs: int) -> None:
    """``ValueError`` unless runs ``seed .. seed + n_runs - 1`` are all validation seeds (an MPC tuning's runs)."""
    from needle_gym.seeds import VALIDATION_SEEDS

    if seed not in VALIDATION_SEEDS or seed + n_runs - 1 not in VALIDATION_SEEDS:
        raise ValueError(f"tuning must use validation seeds {VALIDATION_SEEDS.start}..{VALIDATION_SEEDS.stop - 1}, "
                         f"got seed={seed}, n_runs={n_runs}")


def tune_mpc(candidates: dict, settings=None, n_runs: int = 50, seed: int | None = None) -> dict:
    """Score each ``{label: mpc_kwargs}`` on validation seeds (default: the first of the validation range)."""
    from needle_gym.seeds import VALIDATION_SEEDS

    seed = VALIDATION_SEEDS.start if seed is None else seed
    check_validation_runs(seed, n_runs)
    return {label: evaluate_mpc(settings, n_runs, seed, with_fl=False, **kw) for label, kw in candidates.items()}


def time_solvers(x0=(-3.0, 0.0698131700797732, 0.2617993877991494), rows: int = 200) -> dict:
    """Seconds for one decision from ``x0`` (default [-3 mm, 4 deg, 15 deg], in rad): ``control.optimal.solve_ocp``
    (one row) and the MPC at its defaults (IPOPT; 1 and ``rows`` rows, cold start), on the MPC's default problem
    (horizon, weights, input bound 0.5 rad/s)."""
    import control
    import control.optimal as opt

    from needle_gym.controllers import MPC

    mpc = MPC()
    k, umax, gmax = mpc.curvature, mpc.u_max, mpc.gamma_max

    def upd(t, x, u, params):
        return np.array([np.sin(x[1]), k * np.sin(x[2]), -k * np.cos(x[2]) * np.tan(x[1]) + u[0]])

    def cost(x, u):
        o = max(abs(x[2]) - gmax, 0.0)
        return mpc.q_x * x[0] ** 2 + mpc.q_v * np.sin(x[1]) ** 2 + mpc.q_gamma * o * o + mpc.r_u * (u[0] / umax) ** 2

    def terminal(x, u):
        return mpc.w_terminal * (mpc.q_x * x[0] ** 2 + mpc.q_v * np.sin(x[1]) ** 2)

    sys = control.nlsys(upd, None, states=3, inputs=1, outputs=3)
    tp = np.linspace(0.0, mpc.horizon, mpc.n_moves + 1)
    t0 = time.perf_counter()
    res = opt.solve_ocp(sys, tp, list(x0), cost, [opt.input_range_constraint(sys, [-umax], [umax])],
                        terminal_cost=terminal, initial_guess=np.zeros((1, tp.size)))
    out = dict(control_optimal_s=time.perf_counter() - t0, control_optimal_success=bool(res.success),
               control_optimal_u0=float(res.inputs[0, 0]))
    for n in (1, rows):
        s = np.tile(np.asarray(x0, dtype=np.float64), (n, 1))
        t0 = time.perf_counter()
        u = mpc.plan(s, 0.0)
        out[f"mpc_{n}_rows_s"] = time.perf_counter() - t0
        out[f"mpc_{n}_rows_nit"] = int(np.max(mpc.last_solve["nit"]))  # IPOPT: per row, the most
    out["mpc_u0"] = float(u[0, 0])
    return out
