"""The executor seam without Ray: task order, worker processes, clear errors, the folder lock."""

from __future__ import annotations

import os
import sys
import threading
import time

import pytest

from agents.cli import main
from agents.executors import ExecutorError, ExecutorSpec, LocalExecutor, ProcessExecutor, make_executor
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


def _square_and_pid(offset, task):
    return task * task + offset, os.getpid()


def _fail_on_two(offset, task):
    if task == 2:
        raise ValueError(f"task {task} is bad")
    return task


def _sleep_or_fail(offset, task):
    if task == "fail":
        time.sleep(1.0)
        raise ValueError("task fail is bad")
    time.sleep(120.0)


def _die(offset, task):
    os._exit(3)  # as an out-of-memory kill would: no exception, the process is gone


def test_worker_processes_return_results_in_task_order_with_shared_sent_once():
    with make_executor(ExecutorSpec("local", workers=2)) as executor:
        assert isinstance(executor, ProcessExecutor) and executor.workers == 2
        results = executor.map(_square_and_pid, [3, 1, 2, 0, 5], shared=10, progress=False)
    assert [value for value, _ in results] == [19, 11, 14, 10, 35]
    pids = {pid for _, pid in results}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2


def test_a_failing_task_in_a_worker_process_raises_its_own_error():
    with pytest.raises(ValueError, match="task 2 is bad"):
        ProcessExecutor(2).map(_fail_on_two, [0, 1, 2, 3], progress=False)


def test_a_failing_task_stops_the_running_ones_instead_of_waiting_for_them():
    started = time.monotonic()
    with pytest.raises(ValueError, match="task fail is bad"):
        ProcessExecutor(2).map(_sleep_or_fail, ["sleep", "fail"], progress=False)
    assert time.monotonic() - started < 60.0  # the sleeping task (120 s) was terminated


def test_a_worker_process_that_dies_is_one_clear_error():
    with pytest.raises(ExecutorError, match="a worker process died.*run the command again"):
        ProcessExecutor(2).map(_die, [0, 1], progress=False)


def test_a_set_made_on_2_worker_processes_equals_the_one_made_in_this_process(tmp_path):
    generate(TINY, tmp_path / "local", progress=False)
    with make_executor(ExecutorSpec("local", workers=2)) as executor:
        generate(TINY, tmp_path / "workers", progress=False, executor=executor)
    reference = _files(tmp_path / "local")
    assert len([name for name in reference if name.endswith(".png")]) == 4 * 6
    assert _files(tmp_path / "workers") == reference


def test_bad_executor_flags_are_refused(capsys):
    with pytest.raises(ValueError, match="unknown executor"):
        ExecutorSpec("dask")
    with pytest.raises(ValueError, match="--ray-address needs --executor ray"):
        ExecutorSpec("local", address="auto")
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        ExecutorSpec("local", workers=0)
    with pytest.raises(SystemExit):
        main(["evaluate", "--workers", "0", "--out", "unused"])
    assert "--workers" in capsys.readouterr().err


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


def test_a_finished_set_is_read_while_another_run_holds_its_lock(tmp_path):
    """Two experiments that share one rendered set may start together; only a run that has frames
    to write needs the lock."""
    out = generate(TINY, tmp_path / "set", progress=False)
    with exclusive_lock(out / LOCK_NAME):
        assert generate(TINY, out, progress=False) == out
        sorted(out.rglob("*.png"))[0].unlink()
        with pytest.raises(FolderLockedError, match="being written by another run"):
            generate(TINY, out, progress=False)


def test_the_lock_is_free_again_after_its_holder_ends(tmp_path):
    path = tmp_path / LOCK_NAME
    with exclusive_lock(path):
        with pytest.raises(FolderLockedError):
            with exclusive_lock(path):
                pass
    with exclusive_lock(path):
        pass
