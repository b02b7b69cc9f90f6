"""The Ray executor on a local Ray of 2 CPUs: the same bytes as one process, worker faults."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import pytest

ray = pytest.importorskip("ray")  # a pinned dependency: present wherever `make setup` ran
psutil = pytest.importorskip("psutil")

from agents.executors import ExecutorError, ExecutorSpec, RayExecutor, make_executor  # noqa: E402
from agents.simdata.synthetic import SyntheticConfig, generate, read_manifest  # noqa: E402
from models.io import LOCK_NAME  # noqa: E402

TINY = SyntheticConfig(per_object=2, frames=6, objects=("can", "wrench"), seed=3)


def _files(root):
    """Every file but the lock (which names the process that held it) and its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != LOCK_NAME}


def test_unreachable_ray_address_is_one_clear_error():
    assert not ray.is_initialized()
    with pytest.raises(ExecutorError, match="unreachable"):
        RayExecutor(ExecutorSpec("ray", address="127.0.0.1:9"))


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    # Workers import the library, not the tests: ship this module's task functions by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield
    ray.shutdown()


def _offset(shared, task):
    return shared["offset"] + task, os.getpid()


def test_results_come_back_in_task_order_from_several_workers(local_ray):
    with make_executor(ExecutorSpec("ray")) as executor:
        assert executor.workers == 2
        results = executor.map(_offset, list(range(8)), shared={"offset": 100}, progress=False)
    assert [value for value, _ in results] == list(range(100, 108))
    assert os.getpid() not in {pid for _, pid in results}


def test_a_set_made_on_1_and_on_2_ray_workers_equals_the_local_one(tmp_path, local_ray):
    generate(TINY, tmp_path / "local", progress=False)
    for workers in (1, 2):
        with make_executor(ExecutorSpec("ray", workers=workers)) as executor:
            generate(TINY, tmp_path / f"ray{workers}", progress=False, executor=executor)
    reference = _files(tmp_path / "local")
    assert len([name for name in reference if name.endswith(".png")]) == 4 * 6
    assert _files(tmp_path / "ray1") == reference
    assert _files(tmp_path / "ray2") == reference


def _task_workers():
    return [p for p in psutil.process_iter(["cmdline"]) if (p.info["cmdline"] or [""])[0].startswith("ray::run_task")]


def test_a_worker_killed_mid_task_is_retried_and_the_set_equals_an_uninterrupted_one(tmp_path, local_ray):
    config = SyntheticConfig(per_object=2, frames=30, objects=("can", "wrench"), seed=5)
    generate(config, tmp_path / "reference", progress=False)
    out = tmp_path / "killed"
    killed = []

    def kill_one_worker():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            busy = _task_workers()
            if busy and any(out.rglob("*.png")):  # a task is rendering and has written frames
                os.kill(busy[0].pid, signal.SIGKILL)
                killed.append(busy[0].pid)
            time.sleep(0.01)

    killer = threading.Thread(target=kill_one_worker)
    killer.start()
    with make_executor(ExecutorSpec("ray")) as executor:
        generate(config, out, progress=False, executor=executor)
    killer.join()
    assert killed, "no worker was seen running a task"
    assert not psutil.pid_exists(killed[0]) or psutil.Process(killed[0]).status() == psutil.STATUS_ZOMBIE
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    assert read_manifest(out)["complete"]
    assert _files(out) == _files(tmp_path / "reference")
