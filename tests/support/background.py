"""Subprocess work that the suite starts in the background as soon as the tests are collected (tests/conftest.py).

A test module whose test spends its time waiting on other processes (building and installing the wheel, the zoo's
command lines, the shared Ray cluster) registers that work at import, i.e. at collection: ``register(name, fn,
module=__file__)`` with ``fn(folder) -> result`` (``folder`` empty and its own). :func:`start` runs the jobs of the
collected modules one after the other in one thread, in the order given, while the single-process suite runs the
other tests on the core it leaves idle; the test calls :func:`result` (``name``), which waits for its job and returns
what ``fn`` returned, or raises what it raised. A job only runs processes and writes its folder: it asserts nothing
(the test does), so a failure reaches the test that owns it. Mark such a test ``@pytest.mark.background``: the suite
runs those after the others (tests/conftest.py), so they find their jobs done.
"""

from __future__ import annotations

import json
import os
import pathlib
import pickle
import shutil
import subprocess
import sys
import tempfile
import threading

__all__ = ["register", "register_code", "start", "result", "code_result", "finish"]

_ROOT = str(pathlib.Path(__file__).resolve().parents[2])  # the repository (the package's sources)
#: runs a job's code (:func:`register_code`): ``ARGS`` bound, ``RESULT`` pickled to the file named by argv[2]
_RUNNER = r"""
import json, pickle, sys
import torch
torch.set_num_threads(1)  # one core: the suite's process has the other
ARGS = json.loads(sys.argv[1])
exec(compile(sys.argv[3], "<background job>", "exec"))
with open(sys.argv[2], "wb") as f:
    pickle.dump(RESULT, f)
"""

_JOBS: dict = {}  # name -> (fn, module path)
_RUN: dict = {}  # name -> {"done": Event, "result"/"error": ...}
_STATE: dict = {}


def register(name: str, fn, module: str) -> None:
    """Declare the job ``name`` (``fn(folder) -> result``) of the test module at path ``module``."""
    _JOBS[name] = (fn, str(pathlib.Path(module).resolve()))


def register_code(name: str, code: str, args, module: str) -> None:
    """Declare the job ``name`` that runs Python ``code`` in a process of its own (torch on one thread), with
    ``ARGS`` bound to ``args`` (JSON) and the package importable; the code sets ``RESULT`` (picklable), which
    :func:`code_result` returns. For a test whose time goes into computing figures that it only compares."""
    def run(folder):
        out = folder / "result.pkl"
        env = {**os.environ, "PYTHONPATH": _ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
        proc = subprocess.run([sys.executable, "-c", _RUNNER, json.dumps(args), str(out), code], env=env,
                              capture_output=True, text=True, timeout=900)
        return proc, (pickle.loads(out.read_bytes()) if proc.returncode == 0 else None)

    register(name, run, module)


def code_result(name: str):
    """The ``RESULT`` of the job ``name`` of :func:`register_code` (waiting for it); an AssertionError with the
    process's output if it failed."""
    proc, got = result(name)
    assert proc.returncode == 0, f"background job {name!r} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return got


def start(collected_paths, extra=()) -> None:
    """Run in one background thread, in turn: the registered jobs whose module is among ``collected_paths`` (in
    registration order), then ``extra`` (``[(name, fn), ...]``)."""
    paths = {str(pathlib.Path(p).resolve()) for p in collected_paths}
    jobs = [(n, fn) for n, (fn, m) in _JOBS.items() if m in paths] + list(extra)
    if not jobs:
        return
    root = pathlib.Path(tempfile.mkdtemp(prefix="needle-gym-background-"))
    for name, _ in jobs:
        _RUN[name] = {"done": threading.Event()}

    def work():
        for name, fn in jobs:
            folder = root / name
            folder.mkdir()
            try:
                _RUN[name]["result"] = fn(folder)
            except BaseException as err:  # handed to the test, which reports it
                _RUN[name]["error"] = err
            finally:
                _RUN[name]["done"].set()

    _STATE.update(root=root, thread=threading.Thread(target=work, name="background-jobs", daemon=True))
    _STATE["thread"].start()


def result(name: str, fn=None):
    """What the job ``name`` returned (waiting for it); a job that was not started (its module was not collected
    when the session began, e.g. a test run by its own path in another process) runs here, now, with ``fn``."""
    if name not in _RUN:
        if fn is None:
            fn = _JOBS[name][0]
        folder = pathlib.Path(tempfile.mkdtemp(prefix=f"needle-gym-{name}-"))
        _STATE.setdefault("folders", []).append(folder)
        return fn(folder)
    _RUN[name]["done"].wait()
    if "error" in _RUN[name]:
        raise _RUN[name]["error"]
    return _RUN[name]["result"]


def finish() -> None:
    """Wait for the thread and remove the jobs' folders (the session's end)."""
    if "thread" in _STATE:
        _STATE["thread"].join()
    for folder in [_STATE.get("root"), *_STATE.get("folders", [])]:
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
