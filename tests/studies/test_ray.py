"""The studies on a real two-node Ray cluster (issue 12), started by the test in a loopback-only network namespace
(tests/support/ray_namespace.py; 1 CPU per node): the paper study through ``needle-gym reproduce --ray HEAD:PORT``
writes the same files (tables, CSV, cells, figures) as the serial API run, byte for byte, and its cells ran on both
nodes, and so does ``needle-gym target3d --ray``; a closed-loop study whose cell SIGKILLs its own worker the first
time completes with the serial run's files; a cell that always fails is retried (``max_retries``), then reported
with its settings and error, and the cells that finished are saved whole, no tables written, no temporary file left.
One cluster serves the three tests and the RL sweep's (the fixture ``ray_cluster``: starting Ray costs ~15 s)."""

import csv
import json
import pathlib

import pytest
from ray_controllers import KillOnce
from ray_namespace import ADDRESS, SKIP_REASON, register_driver

from needle_gym.studies.closed_loop import run_closed_loop_study
from needle_gym.studies.paper import run_paper_study

pytestmark = [pytest.mark.ray, pytest.mark.skipif(SKIP_REASON is not None, reason=SKIP_REASON or "")]

TESTS = pathlib.Path(__file__).resolve().parents[1] / "support"
PAPER = ["--runs", "4", "--sweep-runs", "3", "--max-time", "1"]
LOOP = dict(n_runs=3, max_time=1.0, scenarios=("paper-table3",), figures=False)
T3D_ROWS = ["aim-and-spin, obstacle-blind", "aim-and-spin + arc planner, curvature state"]
T3D = ["--runs", "3", "--scenarios", "obstacles", "open", "--ratios", "--max-time", "15", "--no-figures", "--quiet",
       "--rows", *T3D_ROWS]
RETRIES = 1

DRIVER = """
import contextlib, io, json, os, sys
from needle_gym import cli
from needle_gym.studies.closed_loop import run_closed_loop_study
from needle_gym.studies.executor import CellsFailed, RayExecutor
from ray_controllers import AlwaysFails, KillOnce

import time
t0 = time.time()
cfg = json.loads(os.environ["NG_RAY_TEST"])
d, out = cfg["dir"], {}
buf = io.StringIO()
with contextlib.redirect_stdout(buf):
    out["cli_rc"] = cli.main(["reproduce", "--ray", cfg["address"], *cfg["paper"], "--out", d + "/paper"])
out["cli_stdout"] = buf.getvalue()
buf = io.StringIO()
with contextlib.redirect_stdout(buf):
    out["t3d_rc"] = cli.main(["target3d", "--ray", cfg["address"], *cfg["t3d"], "--out", d + "/t3d"])
out["t3d_stdout"] = buf.getvalue()
with RayExecutor(address=cfg["address"], max_retries=cfg["retries"]) as ex:
    marker = d + "/killed.pid"
    run_closed_loop_study(d + "/killed", extra_rows={"killer": (KillOnce(marker), None, {})}, executor=ex,
                          log=lambda *a: None, **cfg["loop"])
    pid = int(open(marker).read())
    try:
        os.kill(pid, 0)
        out["killed_worker_alive"] = True
    except ProcessLookupError:
        out["killed_worker_alive"] = False
    out["killed_pid"] = pid
    try:
        run_closed_loop_study(d + "/failed", extra_rows={"fails": (AlwaysFails(d + "/attempts"), None, {})},
                              executor=ex, log=lambda *a: None, **cfg["loop"])
        out["failures"] = None
    except CellsFailed as exc:
        out["failures"], out["message"] = exc.failures, str(exc)
out["driver_seconds"] = time.time() - t0
json.dump(out, open(d + "/out.json", "w"), default=repr)
"""


def _env(d) -> dict:
    cfg = dict(dir=str(d), address=ADDRESS, paper=PAPER, loop=LOOP, retries=RETRIES, t3d=T3D)
    return {"NG_RAY_TEST": json.dumps(cfg), "PYTHONPATH": str(TESTS)}


register_driver("studies", DRIVER, _env, timeout=240)


@pytest.fixture(scope="module")
def cluster_run(ray_cluster):
    """The driver's run on the suite's shared cluster; returns (its output dict, its folder, the completed
    process)."""
    proc, d = ray_cluster["studies"]
    out_file = d / "out.json"
    assert proc.returncode == 0 and out_file.exists(), f"driver failed ({proc.returncode}):\n{proc.stderr[-4000:]}"
    return json.loads(out_file.read_text()), d, proc


def _files(root: pathlib.Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "run.json"}


def _assert_same_files(serial: pathlib.Path, ray: pathlib.Path):
    a, b = _files(serial), _files(ray)
    assert sorted(a) == sorted(b)
    differ = [name for name in a if a[name] != b[name]]
    assert not differ, f"files differ between the serial and the Ray run: {differ}"


def test_paper_study_on_two_nodes_equals_the_serial_run(cluster_run, tmp_path):
    out, d, _ = cluster_run
    assert out["cli_rc"] == 0, out["cli_stdout"]
    assert "ray: the cells ran on 2 node(s)" in out["cli_stdout"]
    ns = dict(zip(PAPER[::2], PAPER[1::2]))
    run_paper_study(str(tmp_path), n_runs=int(ns["--runs"]), sweep_runs=int(ns["--sweep-runs"]),
                    max_time=float(ns["--max-time"]), log=lambda *a: None)
    _assert_same_files(tmp_path, d / "paper")
    assert any(name.endswith(".png") for name in _files(tmp_path)) and len(list((tmp_path / "cells").iterdir())) == 70


def test_target3d_study_on_two_nodes_equals_the_serial_run(cluster_run, tmp_path):
    from needle_gym.studies.target3d import run_target3d_study

    out, d, _ = cluster_run
    assert out["t3d_rc"] == 0, out["t3d_stdout"]
    run_target3d_study(str(tmp_path), n_runs=3, scenarios=["obstacles", "open"], ratios=[], rows=T3D_ROWS,
                       max_time=15.0, figures=False, log=lambda *a: None)
    # every number but the wall time per decision (a measurement, not a result of the seeds)
    for name in sorted(p.name for p in (tmp_path / "cells").iterdir()):
        a, b = (json.loads((root / "cells" / name).read_text()) for root in (tmp_path, d / "t3d"))
        assert a.pop("result").pop("decision_ms") > 0 and b.pop("result").pop("decision_ms") > 0
        assert a == b
    rows = [list(csv.DictReader(open(root / "target3d.csv"))) for root in (tmp_path, d / "t3d")]
    for row in rows[0] + rows[1]:
        row.pop("decision_ms")
    assert rows[0] == rows[1] and len(rows[0]) == 4


def test_a_worker_killed_mid_study_leaves_a_study_with_the_serial_results(cluster_run, tmp_path):
    out, d, _ = cluster_run
    assert out["killed_pid"] > 0 and out["killed_worker_alive"] is False
    marker = tmp_path / "exists.pid"
    marker.write_text("0")  # serially nothing is killed: the same controller, the same cell key
    run_closed_loop_study(str(tmp_path / "serial"), extra_rows={"killer": (KillOnce(str(marker)), None, {})},
                          log=lambda *a: None, **LOOP)
    _assert_same_files(tmp_path / "serial", d / "killed")


def test_a_failing_cell_is_retried_then_reported_and_nothing_half_written(cluster_run):
    out, d, _ = cluster_run
    assert out["failures"] is not None, "the study did not report the failing cell"
    [(settings, error)] = out["failures"]
    assert settings["row"] == "fails" and settings["controller"] == "AlwaysFails(FL)"
    assert settings["scenario"] == "paper-table3" and settings["n_runs"] == LOOP["n_runs"]
    assert error == "ValueError: planted failure of AlwaysFails"
    assert "fails" in out["message"] and "planted failure" in out["message"]
    assert len((d / "attempts").read_text().split()) == 1 + RETRIES  # tried, then retried
    failed = d / "failed"
    names = sorted(p.name for p in failed.rglob("*") if p.is_file())
    assert all(n.endswith(".json") for n in names) and not any(".tmp" in n for n in names), names
    cells = [json.loads(p.read_text()) for p in (failed / "cells").iterdir()]
    from needle_gym.studies.closed_loop import FILTER_ROWS, TUNED_ROWS, curvature_rows

    n_builtin = 1 + len(FILTER_ROWS) + len(curvature_rows()) + len(TUNED_ROWS) + 1  # and the stack
    assert len(cells) == len(names) == n_builtin  # the built-in rows, whole; not the failed one, no tables
    assert all(set(c) == {"settings", "result"} and c["settings"]["row"] != "fails" for c in cells)

