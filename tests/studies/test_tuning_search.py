"""The gain search of needle_gym.studies.tuning with a stand-in objective (a function of the gains, no rollouts):
the refinement's bracket, the start of the distinct-pole search, the family kept on a tie, the log, the record's
run count."""

import math

import numpy as np
import pytest
import scipy.optimize

from needle_gym.studies import tuning
from needle_gym.studies.tuning import GRID_POINTS, POLE_BOUNDS, load_record, search_pole


@pytest.mark.parametrize("at", [0, 2, GRID_POINTS - 1])
def test_the_refinement_searches_between_the_best_grid_points_neighbours(monkeypatch, at):
    """The bounded search runs on log p between the grid points on either side of the best one (the best one
    itself at an end of the grid)."""
    xs = np.linspace(math.log(POLE_BOUNDS[0]), math.log(POLE_BOUNDS[1]), GRID_POINTS)  # the log grid
    brackets = []
    real = scipy.optimize.minimize_scalar

    def spy(f, bounds, **kw):
        brackets.append(bounds)
        return real(f, bounds=bounds, **kw)

    monkeypatch.setattr(scipy.optimize, "minimize_scalar", spy)
    target = xs[at] + (0.2 if at < GRID_POINTS - 1 else -0.2)  # the minimum between two grid points
    r = search_pole(lambda p: (math.log(p) - target) ** 2)
    lo, hi = max(at - 1, 0), min(at + 1, GRID_POINTS - 1)
    assert brackets == [(xs[lo], xs[hi])]
    assert abs(math.log(r["p"]) - target) < 0.03  # found within xatol


def _stand_in(monkeypatch, value):
    """``_objective`` replaced by ``value(controller)``; the controllers it was asked about."""
    asked = []

    def objective(setting, n_runs, make):
        ctrl = make(setting.u_max)
        asked.append((n_runs, ctrl))
        return value(ctrl)

    monkeypatch.setattr(tuning, "_objective", objective)
    return asked


def test_distinct_poles_start_around_the_triple_pole_and_win_only_when_strictly_better(monkeypatch):
    from needle_gym.controllers import BoundedFeedbackLinearization

    # FL: the same RMSE for any poles, so distinct poles tie with the triple pole: the simpler family is kept
    asked = _stand_in(monkeypatch, lambda c: 1.0 if isinstance(c, BoundedFeedbackLinearization) else 0.5)
    starts = []
    real = tuning.search_poles
    monkeypatch.setattr(tuning, "search_poles", lambda f, start, **kw: starts.append(start) or real(f, start, **kw))
    lines = []
    out = tuning.tune_setting("paper-table3", n_runs=3, log=lines.append)
    p = out["triple_pole"]["poles"][0]
    (start,) = starts
    assert start[0] < -p < start[2] and start[1] == -p  # one magnitude each side of the triple pole
    assert out["distinct_poles"]["rmse_mm"] == out["triple_pole"]["rmse_mm"] == 0.5
    assert out["fl"]["family"] == "triple_pole" and out["fl"]["poles"] == out["triple_pole"]["poles"]
    assert any(line.startswith("  paper-table3: distinct poles ") and f"{out['distinct_poles']['rmse_mm']:.4f} mm"
               in line for line in lines)
    assert {n for n, _ in asked} == {3}


def test_a_setting_is_tuned_by_default_on_the_runs_of_the_shipped_record(monkeypatch):
    asked = _stand_in(monkeypatch, lambda c: 1.0)
    monkeypatch.setattr(tuning, "search_poles", lambda f, start, **kw: {"poles": [-start[1]] * 3, "value": 1.0,
                                                                          "evaluations": 0})
    out = tuning.tune_setting("paper-table3", log=lambda *a: None)
    assert out["n_runs"] == load_record()["settings"]["paper-table3"]["n_runs"]
    assert {n for n, _ in asked} == {out["n_runs"]}
