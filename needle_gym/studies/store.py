"""Result files of a study: one JSON per finished cell, then CSV + Markdown tables, all written atomically.

A study is a grid of cells (filter x controller x scenario x seeds). Each finished cell is saved at once as
``<dir>/cells/<key>.json`` (written to a temporary file, then renamed), so an interrupted study loses at most
the cell it was computing, and a rerun with the same settings skips the cells it already has (``resume``).
The key holds every setting of the cell, so changed settings never reuse stale results. A cell file that cannot
be read (truncated, empty) is named in a warning, moved aside (``.corrupt``) and computed again; temporary files
left by a killed writer are removed when the next store opens the folder.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import re
import warnings
from collections.abc import Callable

__all__ = ["atomic_write", "CellStore", "markdown_table", "write_csv", "remove_stale_tmp", "provenance",
           "PROVENANCE_RE", "git_commit", "write_run_record", "as_number"]


def atomic_write(path: str, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename: readers see all of it or nothing."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    mode = "wb" if isinstance(data, bytes) else "w"
    with open(tmp, mode) as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_tmp(directory: str) -> list[str]:
    """Remove the temporary files :func:`atomic_write` left in ``directory`` (``<name>.tmp<pid>``) whose writer is
    no longer running (a kill or a full disk); returns their paths."""
    if not os.path.isdir(directory):
        return []
    gone = []
    for name in os.listdir(directory):
        stem, sep, pid = name.rpartition(".tmp")
        if sep and stem and pid.isdigit() and (int(pid) == os.getpid() or not _pid_alive(int(pid))):
            path = os.path.join(directory, name)
            try:
                os.remove(path)
                gone.append(path)
            except OSError:
                pass
    return gone


class CellStore:
    """Finished cells of a study under ``directory/cells``; ``get_or_compute`` resumes."""

    def __init__(self, directory: str, *, resume: bool = True):
        self.directory = directory
        self.resume = resume
        self.computed = 0
        self.reused = 0
        self.set_aside: list[str] = []  # cells that could not be read, moved aside to recompute
        self.removed_tmp = remove_stale_tmp(os.path.join(directory, "cells"))

    @staticmethod
    def key(settings: dict) -> str:
        text = json.dumps(settings, sort_keys=True, default=repr)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def path(self, settings: dict) -> str:
        return os.path.join(self.directory, "cells", self.key(settings) + ".json")

    def load(self, settings: dict) -> dict | None:
        """The saved result of the cell ``settings`` (with ``resume``; counted as reused), else None."""
        path = self.path(settings)
        if not (self.resume and os.path.exists(path)):
            return None
        try:
            with open(path) as f:
                saved = json.load(f)
            if not isinstance(saved, dict) or not isinstance(saved.get("result"), dict):
                raise ValueError("not a cell (a JSON object with 'settings' and 'result')")
        except (OSError, UnicodeDecodeError, ValueError) as err:  # truncated, empty or foreign: named, set aside
            aside = f"{path}.corrupt"
            os.replace(path, aside)
            self.set_aside.append(aside)
            warnings.warn(f"cell file {path} could not be read ({err}); moved to {aside} and computed again",
                          stacklevel=2)
            return None
        if saved.get("settings") != json.loads(json.dumps(settings, sort_keys=True, default=repr)):
            return None
        self.reused += 1
        return saved["result"]

    def save(self, settings: dict, result: dict) -> dict:
        """Write the finished cell ``settings`` atomically (counted as computed); returns the result as
        :meth:`load` will read it back (keys sorted), so that a table is the same whether its cells were just
        computed or resumed."""
        text = json.dumps({"settings": settings, "result": result}, sort_keys=True, default=repr, indent=1)
        atomic_write(self.path(settings), text)
        self.computed += 1
        return json.loads(text)["result"]

    def get_or_compute(self, settings: dict, compute: Callable[[], dict]) -> dict:
        """The saved result of the cell ``settings`` if there is one (and ``resume``), else ``compute()`` (saved).
        Many cells at once, on any executor: :func:`~needle_gym.studies.executor.run_cells`."""
        saved = self.load(settings)
        if saved is not None:
            return saved
        return self.save(settings, compute())


def _fmt(v, digits: int = 4) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        if math.isinf(v):
            return "inf"
        return f"{v:.{digits}g}"
    return str(v)


def markdown_table(rows: list[dict], columns: list[str], headers: list[str] | None = None, digits: int = 4) -> str:
    """A Markdown table of ``rows`` (dicts) with the given columns."""
    headers = headers or columns
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(c, ""), digits) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def write_csv(path: str, rows: list[dict]) -> None:
    """All keys of ``rows`` as CSV columns (in first-seen order), written atomically."""
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write(path, buf.getvalue())


def write_run_record(out_dir: str, **meta) -> dict:
    """Write ``out_dir/run.json``: the study's ``meta`` (runs, seed, seconds, cells computed and reused, ...) and
    its ``provenance`` (:func:`provenance`, the line that heads its results pages); returns what it wrote."""
    meta = dict(meta, provenance=provenance().strip())
    atomic_write(os.path.join(out_dir, "run.json"), json.dumps(meta, indent=1))
    return meta


#: a line :func:`provenance` writes (for a page that is the same but for the run that wrote it)
PROVENANCE_RE = re.compile(r"^(Commit \S+|needle-gym \S+ \(installed, no git commit\)), .*\d{4}-\d\d-\d\d\.$", re.M)


def provenance() -> str:
    """The line that heads a results page: the commit, the machine and the date."""
    import datetime
    import platform

    from needle_gym import __version__

    machine = " ".join(x for x in (platform.machine(), platform.processor()) if x)
    commit = git_commit()
    code = f"Commit {commit}" if commit != "unknown" else f"needle-gym {__version__} (installed, no git commit)"
    return (f"{code}, {machine} with {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"{datetime.date.today().isoformat()}.\n\n")


def git_commit() -> str:
    """``git rev-parse HEAD`` of the package's folder (``+dirty`` with uncommitted changes), or ``"unknown"``
    outside a repository (an installed wheel)."""
    import subprocess

    here = os.path.dirname(os.path.abspath(__file__))
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("+dirty" if dirty else "")


def as_number(v) -> float:
    """A cell of a CSV table as a float (NaN for an empty or non-numeric cell)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan
