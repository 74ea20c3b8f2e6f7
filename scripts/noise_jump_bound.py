"""What adapting to the noise jump can reach at best: ``noise-jump`` offline (FL on the true state drives the
needle, every filter on the same recorded frames), the x error after the jump of the recommended filter against a
filter TOLD the true variance from the jump on (the plain UKF, its ``R`` multiplied by the scenario's
``variance_jump_factor`` from ``variance_jump_time`` on: no adaptation to pay), with and without the curvature
state, per window of time after the jump, as a ratio to the UKF told the nominal (issue 10's line: <= 0.7).
Validation seeds only (``needle_gym.seeds.VALIDATION_SEEDS``).

    python scripts/noise_jump_bound.py [--runs 300] [--options '{"vb_forgetting": 0.95}' ...] [--out ...]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from needle_gym.plant.scenarios import get_scenario
from needle_gym.seeds import VALIDATION_SEEDS
from needle_gym.studies.estimation_study import oracle_rollout
from needle_gym.studies.rollout import filter_offline
from needle_gym.studies.script_args import write_report

WINDOWS = ((30.0, 32.0), (32.0, 35.0), (35.0, 40.0), (40.0, 50.0), (50.0, None))


def x_errors(ro, name: str, options=None, curvature: bool = False, told_jump=None) -> np.ndarray:
    """``|x_hat - x|`` ``(R, T+1)`` of preset ``name`` run offline on ``ro`` as the env runs it
    (:func:`needle_gym.studies.rollout.filter_offline`); ``told_jump = (t0, factor)``: the filter's ``R`` is
    multiplied by ``factor`` before the update with the first frame at ``t >= t0`` (the plain filters only: an
    adaptive noise estimate would overwrite it)."""
    switch = None if told_jump is None else int(np.ceil(told_jump[0] / ro.dt - 1e-9))

    def tell(k, est):
        if k == switch:
            est.filter.R = est.filter.R * told_jump[1]

    out = filter_offline(ro, name, options, estimate_curvature=curvature, before_step=tell)
    if out[2].any():
        raise RuntimeError(f"{name}: a filter diverged on the validation seeds; the windows would hide it")
    return np.abs(out[0][:, :, 0] - ro.state[:, :, 0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=300)
    ap.add_argument("--options", nargs="*", default=[], help="extra robust-ukf options to compare, as JSON objects")
    ap.add_argument("--out", default="results/noise_jump_bound")
    a = ap.parse_args(argv)
    if not 1 <= a.runs <= len(VALIDATION_SEEDS):
        ap.error(f"--runs must be in 1..{len(VALIDATION_SEEDS)} (validation seeds), got {a.runs}")
    extra = []
    for text in a.options:
        try:
            opts = json.loads(text)
        except ValueError as err:
            ap.error(f"--options: {text!r} is not JSON ({err})")
        if not isinstance(opts, dict):
            ap.error(f"--options: {text!r} must be a JSON object of robust-ukf options")
        extra.append(opts)
    sc = get_scenario("noise-jump")
    jump = (sc.noise.variance_jump_time, sc.noise.variance_jump_factor)
    ro = oracle_rollout(sc, a.runs, VALIDATION_SEEDS.start)
    t = np.arange(ro.measurement.shape[1]) * ro.dt
    cases = [("ukf (told the nominal)", "ukf", None, False, None),
             ("robust-ukf", "robust-ukf", None, False, None),
             ("robust-ukf +k'", "robust-ukf", None, True, None),
             ("ukf told the true variance", "ukf", None, False, jump),
             ("ukf +k' told the true variance", "ukf", None, True, jump)]
    cases += [(f"robust-ukf +k' {json.dumps(o)}", "robust-ukf", o, True, None) for o in extra]
    masks = [("t >= 30 s (the issue's)", t >= jump[0])]
    masks += [(f"{lo:g}-{hi:g} s" if hi else f">= {lo:g} s", (t >= lo) & (t < (hi if hi else np.inf)))
              for lo, hi in WINDOWS]
    rows, ref = [], None
    for label, name, opts, curv, told in cases:
        e = x_errors(ro, name, opts, curv, told)
        means = [float(e[:, m].mean()) for _, m in masks]
        ref = ref or means
        rows.append({"filter": label, **{w: f"{v:.4f} ({v / r:.3f}x)" for (w, _), v, r in zip(masks, means, ref)}})
        print(label, " ".join(f"{v:.4f}" for v in means), flush=True)
    write_report(a.out, "bound.md", "noise-jump: mean |x error| (mm) after the jump, and its ratio to the UKF told the "
                 "nominal", f"Offline, FL on the true state drives the needle; validation seeds "
                 f"{VALIDATION_SEEDS.start}..{VALIDATION_SEEDS.start + a.runs - 1}; 'told the true variance': "
                 f"R x {jump[1]:g} from t = {jump[0]:g} s.", rows, list(rows[0]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
