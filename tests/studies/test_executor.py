"""The executor layer of the studies without Ray (needle_gym.studies.executor): a failing cell is reported with
its settings and error while the others are saved, and bad arguments are refused by name. The Ray side:
tests/studies/test_ray.py."""

import os

import pytest
from ray_controllers import AlwaysFails

from needle_gym.studies.closed_loop import run_closed_loop_study
from needle_gym.studies.executor import CellsFailed, SerialExecutor, resolve_executor

LOOP = dict(n_runs=2, max_time=0.5, scenarios=("paper-table3",), figures=False)


def _n_builtin() -> int:
    """The closed-loop study's built-in rows: the oracle, each filter + FL, the CE rows, the tuned rows, the stack."""
    from needle_gym.studies.closed_loop import FILTER_ROWS, TUNED_ROWS, curvature_rows

    return 1 + len(FILTER_ROWS) + len(curvature_rows()) + len(TUNED_ROWS) + 1


def test_serial_failing_cell_is_reported_and_the_others_saved(tmp_path):
    """The same contract without Ray (not retried): the other cells are saved, the error names the cell."""
    attempts = tmp_path / "attempts"
    with pytest.raises(CellsFailed, match="planted failure") as exc:
        run_closed_loop_study(str(tmp_path / "s"), extra_rows={"fails": (AlwaysFails(str(attempts)), None, {})},
                              log=lambda *a: None, **LOOP)
    assert [s["row"] for s, _ in exc.value.failures] == ["fails"]
    assert len(attempts.read_text().split()) == 1
    assert sorted(os.listdir(tmp_path / "s")) == ["cells"] and len(os.listdir(tmp_path / "s" / "cells")) == _n_builtin()


def test_executor_arguments_are_checked():
    with pytest.raises(ValueError, match="executor or ray_address"):
        resolve_executor(SerialExecutor(), "127.0.0.1:6379")
    with pytest.raises(TypeError, match="executor must be an Executor"):
        resolve_executor("ray", None)
    with pytest.raises(TypeError, match="executor must be an Executor"):
        run_closed_loop_study("unused", executor=object(), **LOOP)
    from needle_gym.studies.executor import RayExecutor

    for kwargs, name in ((dict(num_cpus=0), "num_cpus"), (dict(max_retries=-1), "max_retries"),
                         (dict(address=""), "address")):
        with pytest.raises(ValueError, match=name):  # refused before Ray is started
            RayExecutor(**kwargs)


@pytest.mark.parametrize("argv, says", [
    (["reproduce", "--ray-cpus", "2"], "--ray-cpus needs --ray"),
    (["closed-loop", "--ray", "127.0.0.1:1", "--ray-cpus", "2"], "--ray-cpus is for a local Ray"),
])
def test_cli_ray_options_are_checked_before_anything_runs(capsys, argv, says):
    from needle_gym import cli

    assert cli.main(argv) == 2
    assert says in capsys.readouterr().err
