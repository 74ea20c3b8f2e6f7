"""Where the cells of a study are computed: in this process (:class:`SerialExecutor`, the default) or as Ray tasks
on one machine or a cluster (:class:`RayExecutor`, the ``distributed`` extra; Ray is imported only there).

A study describes its work as :class:`Job` s, pure function calls ``fn(*args, **kwargs)`` whose arguments may be
other jobs (a rollout that several cells filter: computed once, its result passed on), and its cells as
:class:`Cell` s (the settings that key the cell in the :class:`~needle_gym.studies.store.CellStore`, and the job
that computes it). :func:`run_cells` computes the cells the store does not hold, through the executor, and the
DRIVER (this process) writes each finished cell atomically as it comes in, so the store holds only complete
cells whoever computed them; a progress bar counts finished cells. Results come back in the cells' order, so
the tables are the same whatever order the cells finished in; every cell is seeded by its settings alone, so a
Ray run is bit-identical to a serial one. A cell that fails (on Ray: after ``max_retries`` retries) does not
stop the others; once they are in, :class:`CellsFailed` names each failed cell's settings and error (nothing of
the failed cell is written, and the study writes no tables).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Job", "Cell", "JobFailed", "CellsFailed", "Executor", "SerialExecutor", "RayExecutor", "run_cells",
           "resolve_executor", "progress_bar"]


@dataclass(eq=False)
class Job:
    """``fn(*args, **kwargs)``; a :class:`Job` among ``args`` (top level) is replaced by its result. ``fn`` must be
    importable by name (a module-level function) to run on Ray."""

    fn: Callable
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)


@dataclass(eq=False)
class Cell:
    """A cell of a study: ``settings`` (its key in the store) and the ``job`` computing its result dict; with
    ``split`` the job returns ``(result, aux)``: ``result`` is stored, ``aux`` (e.g. arrays for the figures)
    only handed back."""

    settings: dict
    job: Job
    split: bool = False


@dataclass
class JobFailed:
    """A job that raised (on Ray: its last retry). ``error``: ``"Type: message"`` of the exception."""

    error: str
    exception: BaseException | None = None


class CellsFailed(RuntimeError):
    """Cells that failed, with their settings and errors: ``failures = [(settings, error), ...]``."""

    def __init__(self, failures: list[tuple[dict, str]]):
        self.failures = failures
        lines = [f"{len(failures)} cell(s) failed (the cells that finished are saved; no tables written):"]
        lines += [f"  cell {settings}: {error}" for settings, error in failures]
        super().__init__("\n".join(lines))


def _describe(exc: BaseException) -> str:
    cause = getattr(exc, "cause", None)  # a RayTaskError holds the task's own exception
    exc = cause if isinstance(cause, BaseException) else exc
    return f"{type(exc).__name__}: {exc}"


def _call(fn, kwargs, *args):
    return fn(*args, **kwargs)


class Executor:
    """Runs :class:`Job` s; a job's result is computed once per executor (``close()`` forgets them)."""

    def run(self, jobs: Sequence[Job], on_done: Callable[[int, Any], None] | None = None,
            deadline: float | None = None) -> list:
        """Each job's result (or a :class:`JobFailed`), in the order of ``jobs``; ``on_done(i, outcome)`` is called
        in this process as job ``i`` finishes. With ``deadline`` (a :func:`time.perf_counter` time) no job starts
        after it; those jobs give None."""
        raise NotImplementedError

    def get(self, job: Job):
        """The result of ``job`` here (computed if needed; raises what it raised)."""
        raise NotImplementedError

    def close(self) -> None:
        """Forget the results (and, for Ray, disconnect if this executor connected)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SerialExecutor(Executor):
    """Every job in this process, one after the other, in the order given (the default)."""

    def __init__(self):
        self._memo: dict[int, tuple[Job, Any]] = {}

    def get(self, job: Job):
        hit = self._memo.get(id(job))
        if hit is None:
            args = [self.get(a) if isinstance(a, Job) else a for a in job.args]
            hit = self._memo[id(job)] = (job, _call(job.fn, job.kwargs, *args))
        return hit[1]

    def run(self, jobs, on_done=None, deadline=None):
        out = []
        for i, job in enumerate(jobs):
            if deadline is not None and time.perf_counter() > deadline:
                out.append(None)
                continue
            try:
                value = self.get(job)
            except Exception as exc:  # reported with the cell's settings by run_cells
                value = JobFailed(_describe(exc), exc)
            self._memo.pop(id(job), None)  # a top-level job's result is the caller's now
            out.append(value)
            if on_done is not None:
                on_done(i, value)
        return out

    def close(self):
        self._memo.clear()


class RayExecutor(Executor):
    """Every job as a Ray task (``max_retries`` retries, of a crashed worker as of an exception); a job's inputs
    are Ray objects, fetched by the node that needs them. All jobs are submitted at once (Ray's scheduler fills
    the CPUs as their inputs are ready), except with a ``deadline``: then at most ``window`` (default the
    cluster's CPUs) are in flight, so that no job starts after it.

    ``address``: a running cluster (``"HEAD:PORT"``, ``"auto"``); None starts a local Ray with ``num_cpus``
    CPUs (None: all), without the dashboard. If Ray is already initialised, it is used as it is. ``init_kwargs``
    go to :func:`ray.init` (e.g. ``runtime_env``). ``nodes_used()``: the ids of the nodes the jobs ran on."""

    def __init__(self, address: str | None = None, num_cpus: int | None = None, *, max_retries: int = 3,
                 window: int | None = None, **init_kwargs):
        if num_cpus is not None and (not isinstance(num_cpus, int) or num_cpus < 1):
            raise ValueError(f"num_cpus must be None or an integer >= 1, got num_cpus={num_cpus!r}")
        if not isinstance(max_retries, int) or max_retries < 0:
            raise ValueError(f"max_retries must be an integer >= 0, got max_retries={max_retries!r}")
        if address is not None and not (isinstance(address, str) and address):
            raise ValueError(f"address must be None (a local Ray) or 'HOST:PORT' / 'auto', got address={address!r}")
        try:
            import ray
        except ImportError as err:
            raise ImportError("RayExecutor needs Ray: pip install 'needle-gym[distributed]'") from err
        self._ray = ray
        self._owned = not ray.is_initialized()
        if self._owned:
            if address is None:
                ray.init(num_cpus=num_cpus, include_dashboard=False, **init_kwargs)
            else:
                if num_cpus is not None:
                    raise ValueError(f"num_cpus is for a local Ray; the cluster at address={address!r} has its own")
                ray.init(address=address, **init_kwargs)
        self.window = int(window) if window is not None else max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._task = ray.remote(max_retries=max_retries, retry_exceptions=True)(_ray_call)
        self._refs: dict[int, tuple[Job, Any]] = {}
        self._nodes: list = []

    def _submit(self, job: Job):
        hit = self._refs.get(id(job))
        if hit is None:
            args = [self._submit(a) if isinstance(a, Job) else a for a in job.args]
            ref, node = self._task.options(num_returns=2).remote(job.fn, job.kwargs, *args)
            self._nodes.append(node)
            hit = self._refs[id(job)] = (job, ref)
        return hit[1]

    def get(self, job: Job):
        return self._ray.get(self._submit(job))

    def run(self, jobs, on_done=None, deadline=None):
        ray = self._ray
        out: list = [None] * len(jobs)
        pending: dict = {}
        nxt = 0
        while nxt < len(jobs) or pending:
            while nxt < len(jobs) and (deadline is None or len(pending) < self.window):
                if deadline is not None and time.perf_counter() > deadline:
                    nxt = len(jobs)  # no job starts after the deadline
                    break
                pending[self._submit(jobs[nxt])] = nxt
                nxt += 1
            if not pending:
                break
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i = pending.pop(ref)
                try:
                    value = ray.get(ref)
                except Exception as exc:  # the task's exception after its retries, or a lost worker/node
                    value = JobFailed(_describe(exc), exc)
                self._refs.pop(id(jobs[i]), None)
                out[i] = value
                if on_done is not None:
                    on_done(i, value)
        return out

    def nodes_used(self) -> set[str]:
        """The ids of the nodes that ran this executor's jobs so far."""
        ready, _ = self._ray.wait(self._nodes, num_returns=len(self._nodes), timeout=0)
        return set(self._ray.get(ready))

    def close(self):
        self._refs.clear()
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()
        self._owned = False


def _ray_call(fn, kwargs, *args):
    """The body of every Ray task: ``fn(*args, **kwargs)`` and the id of the node it ran on."""
    import ray

    return _call(fn, kwargs, *args), ray.get_runtime_context().get_node_id()


def resolve_executor(executor: Executor | None, ray_address: str | None) -> tuple[Executor, bool]:
    """The executor a study runs on and whether the study made it (then it closes it): ``executor`` itself, else
    a :class:`RayExecutor` at ``ray_address``, else a :class:`SerialExecutor`."""
    if executor is not None and ray_address is not None:
        raise ValueError(f"give executor or ray_address, not both (got executor={executor!r}, "
                         f"ray_address={ray_address!r})")
    if executor is not None:
        if not isinstance(executor, Executor):
            raise TypeError(f"executor must be an Executor (SerialExecutor, RayExecutor), got {executor!r}")
        return executor, False
    if ray_address is not None:
        return RayExecutor(address=ray_address), True
    return SerialExecutor(), True


def progress_bar(enabled: bool, **tqdm_kwargs):
    """A tqdm bar on stderr (``tqdm_kwargs``: total, desc, unit, ...), or None when not ``enabled``."""
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(**tqdm_kwargs)


def run_cells(store, cells: Sequence[Cell], executor: Executor, *, progress: bool = False,
              deadline: float | None = None) -> tuple[list, list]:
    """``(results, aux)`` of ``cells`` in their order: each cell from ``store`` if it holds it, else computed by
    ``executor`` and saved by this process as it finishes. A cell not started before ``deadline`` gives None.
    Raises :class:`CellsFailed` (after every other cell is in and saved) if any cell failed."""
    results: list = [None] * len(cells)
    aux: list = [None] * len(cells)
    todo = []
    for i, cell in enumerate(cells):
        saved = store.load(cell.settings)
        if saved is None:
            todo.append(i)
        else:
            results[i] = saved
    bar = progress_bar(progress, total=len(cells), initial=len(cells) - len(todo), desc="cells", unit="cell")
    failures = []

    def done(k, value):
        cell = cells[todo[k]]
        if isinstance(value, JobFailed):
            failures.append((cell.settings, value.error))
        else:
            result, extra = value if cell.split else (value, None)
            results[todo[k]], aux[todo[k]] = store.save(cell.settings, result), extra
        if bar is not None:
            bar.update(1)

    executor.run([cells[i].job for i in todo], done, deadline)
    if bar is not None:
        bar.close()
    if failures:
        raise CellsFailed(failures)
    return results, aux
