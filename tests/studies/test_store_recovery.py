"""The result store survives bad files: a truncated or empty cell is named, moved aside and computed again; the
temporary files of a writer that died are removed when the folder is opened again."""

import json
import os
import subprocess
import sys

import pytest

from needle_gym.studies.store import CellStore, remove_stale_tmp


@pytest.mark.parametrize("content", ["", '{"settings": {"a": 1}, "res', "[1, 2]", '{"settings": {"a": 1}}'])
def test_a_bad_cell_is_named_set_aside_and_recomputed(tmp_path, content):
    store = CellStore(str(tmp_path))
    store.save({"a": 1}, {"v": 1.0})
    path = store.path({"a": 1})
    with open(path, "w") as f:
        f.write(content)
    again = CellStore(str(tmp_path))
    with pytest.warns(UserWarning, match=os.path.basename(path)):
        r = again.get_or_compute({"a": 1}, lambda: {"v": 2.0})
    assert r == {"v": 2.0} and again.computed == 1 and again.set_aside == [path + ".corrupt"]
    assert json.load(open(path))["result"] == {"v": 2.0} and os.path.exists(path + ".corrupt")


def test_the_temporary_files_of_a_dead_writer_are_removed(tmp_path):
    cells = tmp_path / "cells"
    cells.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = cells / f"abc.json.tmp{dead}"
    stale.write_text("{")
    alive = cells / f"def.json.tmp{os.getppid()}"  # a live process's (the test runner's parent): kept
    alive.write_text("{")
    keep = cells / "abc.json"
    keep.write_text("{}")
    store = CellStore(str(tmp_path))
    assert store.removed_tmp == [str(stale)]
    assert not stale.exists() and alive.exists() and keep.exists()
    assert remove_stale_tmp(str(tmp_path / "nothing")) == []
