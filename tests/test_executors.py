"""The executor seam without Ray: task order, progress, clear errors, the folder lock."""

from __future__ import annotations

import sys
import threading

import pytest

from agents.cli import main
from agents.executors import ExecutorError, ExecutorSpec, LocalExecutor, make_executor
from agents.simdata.config import SyntheticConfig
from agents.simdata.synthetic import generate
from models.io import FolderLockedError, LOCK_NAME, exclusive_lock

TINY = SyntheticConfig(per_object=2, frames=6, objects=("can", "wrench"), seed=3)


def _square(offset, task):
    return task * task + offset


def _files(root):
    """Every file but the lock (which names the process that held it) and its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != LOCK_NAME}


def test_local_executor_returns_results_in_task_order():
    with make_executor() as executor:
        assert isinstance(executor, LocalExecutor)
        assert executor.map(_square, [3, 1, 2], shared=10, progress=False) == [19, 11, 14]


def test_bad_executor_flags_are_refused():
    with pytest.raises(ValueError, match="unknown executor"):
        ExecutorSpec("dask")
    with pytest.raises(ValueError, match="--ray-address needs --executor ray"):
        ExecutorSpec("local", address="auto")


def test_executor_ray_without_ray_installed_names_the_problem(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(ExecutorError, match="needs Ray, which is not installed"):
        make_executor(ExecutorSpec("ray"))
    assert main(["make-synthetic", "--per-object", "1", "--frames", "2", "--out", str(tmp_path),
                 "--executor", "ray"]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "needs Ray" in error[0]


def test_a_second_run_into_a_busy_folder_is_refused_and_the_first_finishes_clean(tmp_path):
    reference = tmp_path / "reference"
    generate(TINY, reference, progress=False)
    out = tmp_path / "busy"
    started, release = threading.Event(), threading.Event()

    class SlowExecutor(LocalExecutor):
        def map(self, *args, **kwargs):
            started.set()
            release.wait(30)
            return super().map(*args, **kwargs)

    first = threading.Thread(target=generate, args=(TINY, out), kwargs={"progress": False, "executor": SlowExecutor()})
    first.start()
    try:
        assert started.wait(30)
        with pytest.raises(FolderLockedError, match="being written by another run"):
            generate(TINY, out, progress=False)
    finally:
        release.set()
        first.join()
    assert _files(out) == _files(reference)


def test_the_lock_is_free_again_after_its_holder_ends(tmp_path):
    path = tmp_path / LOCK_NAME
    with exclusive_lock(path):
        with pytest.raises(FolderLockedError):
            with exclusive_lock(path):
                pass
    with exclusive_lock(path):
        pass
