"""The Ray executor on a local Ray of 2 CPUs: the same bytes as one process, worker faults; the
evaluation and policy checks also run on 2 local worker processes (ProcessExecutor)."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time

import numpy as np
import pytest

ray = pytest.importorskip("ray")  # a pinned dependency: present wherever `make setup` ran
psutil = pytest.importorskip("psutil")

from dataclasses import replace  # noqa: E402

from agents.executors import ExecutorError, ExecutorSpec, RayExecutor, make_executor  # noqa: E402
from agents.simdata.config import SyntheticConfig  # noqa: E402
from agents.simdata.synthetic import generate, read_manifest  # noqa: E402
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
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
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
    """Task workers of the Ray this test started (its raylet is a child of this process): a
    worker of any other Ray on the machine (someone's running job) must never be killed."""
    workers = []
    for process in psutil.Process().children(recursive=True):
        try:
            if (process.cmdline() or [""])[0].startswith("ray::run_task"):
                workers.append(process)
        except psutil.Error:  # ended while we looked
            pass
    return workers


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


TIMINGS = ("decision_ms_median", "step_ms_median", "episode_ms_median")
"""The only fields of report.json measured in the run (everything else must match)."""


def _without_timings(report: dict) -> dict:
    report = json.loads(json.dumps(report))
    for condition in report["conditions"].values():
        for metrics in condition["agents"].values():
            for key in TIMINGS:
                metrics.pop(key)
    report["protocol"]["config"].pop("out_dir")
    return report


SHARDED = [ExecutorSpec("ray"), ExecutorSpec("local", workers=2)]


@pytest.mark.parametrize("spec", SHARDED, ids=["ray", "processes"])
def test_evaluate_sharded_over_workers_gives_the_local_report(tmp_path, local_ray, spec):
    from agents.evaluation.evaluate import EvaluateConfig, evaluate
    from agents.training.config import TrainConfig
    from agents.training.ppo import train_policy
    from tests.fixtures import synthetic_look_table

    table = synthetic_look_table(np.random.default_rng(2), num_classes=4, sequences_per_class=2)
    policy = train_policy(TrainConfig(out_dir=tmp_path / "proposed", timesteps=128, n_envs=2, n_steps=64,
                                      batch_size=64, n_epochs=1, checkpoint_every=128, bench_steps=100), table=table)
    base = EvaluateConfig(agents=("proposed", "greedy_eig", "random", "sweep"), episodes=60, seed=4,
                          policy_dirs=(("proposed", policy),), live_timing_episodes=0, warmup_episodes=2,
                          episodes_per_task=25)
    local = evaluate(replace(base, out_dir=tmp_path / "local"), table=table)
    with make_executor(spec) as executor:
        sharded = evaluate(replace(base, out_dir=tmp_path / "sharded"), table=table, executor=executor)
    on_disk = json.loads((tmp_path / "sharded" / "report.json").read_text())
    assert _without_timings(on_disk) == _without_timings(sharded) == _without_timings(local)
    assert local["conditions"]["clean"]["agents"]["proposed"]["episodes"] == 60


@pytest.mark.parametrize("spec", SHARDED, ids=["ray", "processes"])
def test_policies_trained_as_tasks_on_workers_equal_the_local_ones(tmp_path, local_ray, spec):
    import torch
    from sb3_contrib import MaskablePPO

    from agents.training.config import TrainConfig
    from agents.training.ppo import train_policies
    from tests.fixtures import synthetic_look_table

    table = synthetic_look_table(np.random.default_rng(2), num_classes=4, sequences_per_class=2)
    base = TrainConfig(timesteps=128, n_envs=2, n_steps=64, batch_size=64, n_epochs=1, checkpoint_every=128,
                       bench_steps=50)

    def configs(root):
        return [replace(base, seed=seed, out_dir=root / f"seed{seed}") for seed in (0, 1)]

    local = train_policies(configs(tmp_path / "local"), table=table)
    with make_executor(spec) as executor:
        remote = train_policies(configs(tmp_path / "workers"), table=table, executor=executor)
    params = [[MaskablePPO.load(folder / "policy.zip", device="cpu").policy.state_dict() for folder in run]
              for run in (local, remote)]
    for mine, theirs in zip(*params):
        assert mine.keys() == theirs.keys()
        assert all(torch.equal(mine[key], theirs[key]) for key in mine)
    assert not all(torch.equal(params[0][0][key], params[0][1][key]) for key in params[0][0])  # seeds differ


def test_bench_scale_renders_the_same_set_on_every_executor(local_ray):
    from agents.simdata.scale_bench import bench_scale

    figures = bench_scale(replace(TINY, per_object=1, frames=2))
    assert figures["identical_to_local"] is True
    assert figures["frames"] == 2 * 1 * 2 and figures["tasks"] == 2
    for key in ("local_fps", "processes_2_workers_fps", "ray_1_worker_fps", "ray_2_workers_fps"):
        assert figures[key] > 0
    # the speed-up is the ratio of the unrounded rates: it agrees with the rates as reported (2
    # decimals) to within their rounding and its own (3 decimals)
    local, processes = figures["local_fps"], figures["processes_2_workers_fps"]
    rounding = 0.0005 + 0.005 * (1 + processes / local) / local
    assert figures["speedup_2_processes"] == pytest.approx(processes / local, abs=rounding)
