"""The paper study on Ray (a local Ray of 2 CPUs) against the serial run, both in one process that runs inside a
network namespace of its own with only loopback (``unshare --net --pid --fork --mount-proc``, as every Ray process
of this project's tests and benchmarks: Ray can neither listen on nor probe any other address).

Rows (called by ``needle-gym bench``; ``python -m needle_gym.bench.studies [--quick]`` prints them):

* the serial paper study (``run_paper_study``, tables only: the cells are what Ray spreads; the figures are drawn
  by the driver either way), 1,000 runs per table cell and 300 per sweep cell (the defaults);
* the same study as Ray tasks, its wall time without Ray's start-up, ``ratio = serial / Ray`` (target >= 1.6);
* Ray's start-up: ``ray.init(num_cpus=2)`` plus one trivial task per CPU (the workers up);
* the CPU seconds of the Ray run (all processes of the namespace: driver, Ray's daemons, workers) against the
  serial run's, a figure that does not depend on the machine's other load (Ray's overhead);
* whether the Ray run's tables are byte-identical to the serial run's.

One timed run each (``repeats`` is not used: a run takes minutes); ``quick``: 100 / 30 runs per cell.
Without the ``distributed`` extra or where namespaces cannot be made (not root), the rows say why, with no
figure. Ray gets its own ``HOME`` and temporary folder, shared with no other Ray on the machine.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

__all__ = ["run", "measure", "main"]

TARGET = 1.6
CPUS = 2
_UNSHARE = ["unshare", "--net", "--pid", "--fork", "--mount-proc", "--kill-child"]
_TABLES = ("table1.md", "table2.md", "table3.md", "table4.md", "tables.csv", "sensitivity.md", "sensitivity.csv")


def measure(n_runs: int, sweep_runs: int, tmp: str) -> dict:
    """Serial, then Ray (start-up timed apart); in THIS process: call it inside the namespace."""
    import ray

    from needle_gym.studies.executor import RayExecutor
    from needle_gym.studies.paper import run_paper_study

    def quiet(*a):
        return None

    t0, c0 = time.perf_counter(), _cpu_seconds()
    run_paper_study(os.path.join(tmp, "serial"), n_runs=n_runs, sweep_runs=sweep_runs, figures=False, log=quiet)
    serial, serial_cpu = time.perf_counter() - t0, _cpu_seconds() - c0
    t0 = time.perf_counter()
    ex = RayExecutor(num_cpus=CPUS, _temp_dir=os.path.join(tmp, "ray"))
    ray.get([ray.remote(lambda: None).remote() for _ in range(CPUS)])
    startup = time.perf_counter() - t0
    try:
        t0, c0 = time.perf_counter(), _cpu_seconds()
        run_paper_study(os.path.join(tmp, "on_ray"), n_runs=n_runs, sweep_runs=sweep_runs, figures=False, log=quiet,
                        executor=ex)
        on_ray, ray_cpu = time.perf_counter() - t0, _cpu_seconds() - c0
    finally:
        ex.close()

    def tables(d):
        return [open(os.path.join(tmp, d, f), "rb").read() for f in _TABLES]

    return dict(serial=serial, ray=on_ray, startup=startup, identical=tables("serial") == tables("on_ray"),
                n_runs=n_runs, sweep_runs=sweep_runs, serial_cpu=serial_cpu, ray_cpu=ray_cpu)


def _cpu_seconds() -> float:
    """CPU seconds (user + system) of every process in sight: inside the namespace, this run's alone (the
    driver, Ray's daemons and workers), so the figure does not depend on what else the machine runs."""
    import psutil

    total = 0.0
    for p in psutil.process_iter():
        try:
            t = p.cpu_times()
        except psutil.Error:
            continue
        total += t.user + t.system
    return total


def _in_namespace(quick: bool) -> dict:
    tmp = tempfile.mkdtemp(prefix="nsbench.", dir="/tmp")
    try:
        env = dict(os.environ, HOME=tmp, RAY_USAGE_STATS_ENABLED="0")
        env.pop("RAY_ADDRESS", None)
        cmd = f"ip link set lo up && exec {sys.executable} -m needle_gym.bench.studies --child {tmp}" + (
            " --quick" if quick else "")
        r = subprocess.run([*_UNSHARE, "bash", "-c", cmd], capture_output=True, text=True, env=env, timeout=3600)
        if r.returncode != 0:
            raise RuntimeError(f"the namespaced run failed ({r.returncode}): {r.stderr.strip()[-2000:]}")
        return json.loads(r.stdout.strip().splitlines()[-1])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _skip(reason: str) -> list[dict]:
    return [dict(name=f"paper study on Ray, {CPUS} CPUs vs serial (skipped: {reason})", value=math.nan, unit="-",
                 target=f">= {TARGET} x serial", ok=None)]


def run(repeats: int = 1, quick: bool = False) -> list[dict]:
    """The rows of the module docstring (``repeats`` unused: one run each)."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return _skip("ray is not installed: pip install 'needle-gym[distributed]'")
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return _skip("unshare / ip not found")
    probe = subprocess.run([*_UNSHARE, "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        return _skip(f"no network namespace here ({probe.stderr.strip()})")
    m = _in_namespace(quick)
    runs = f"{m['n_runs']} runs per cell, {m['sweep_runs']} per sweep cell, tables only"
    ratio = m["serial"] / m["ray"]
    return [
        dict(name=f"paper study, serial ({runs})", value=m["serial"], unit="s", target="-", ok=True),
        dict(name=f"paper study on Ray, {CPUS} CPUs, without start-up", value=m["ray"], unit="s", ratio=ratio,
             target=f">= {TARGET} x faster than serial", ok=ratio >= TARGET),
        dict(name=f"Ray start-up (ray.init(num_cpus={CPUS}) + first tasks)", value=m["startup"], unit="s",
             ratio=m["serial"] / (m["ray"] + m["startup"]), target="- (ratio: with start-up)", ok=True),
        dict(name="CPU seconds, Ray run (all its processes) / serial run", value=m["ray_cpu"], unit="CPU s",
             ratio=m["ray_cpu"] / m["serial_cpu"], target="- (Ray's overhead; 1 = none)", ok=True),
        dict(name="Ray tables byte-identical to serial", value=float(m["identical"]), unit="1 = yes", target="1",
             ok=bool(m["identical"])),
    ]


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    n_runs, sweep_runs = (100, 30) if quick else (1000, 300)
    if "--child" in argv:
        print(json.dumps(measure(n_runs, sweep_runs, argv[argv.index("--child") + 1])))
        return
    for row in run(quick=quick):
        print(f"{row['name']:70s} {row['value']:10.3f} {row['unit']}  ratio {row.get('ratio', float('nan')):.3f}  "
              f"target {row['target']}  {'ok' if row['ok'] else 'MISSED' if row['ok'] is False else '-'}")


if __name__ == "__main__":
    main()
