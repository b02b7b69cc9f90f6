"""``bench scale``: frames per second of making a synthetic set in one process, on 2 local worker
processes and on Ray.

The same set (``per_object`` draws of every catalogue object, ``frames`` looks each: one task per
sequence) is rendered four times into fresh folders: by :class:`agents.executors.LocalExecutor`
in this process, by :class:`agents.executors.ProcessExecutor` on 2 worker processes (timed with
their start-up, which every command pays once per map), then on Ray with at most 1 and at most 2
tasks in flight. Ray's workers are
started and warmed up (modules imported, one tiny set rendered) before timing, so the figures
are steady-state throughput; the start-up is reported apart (``ray_start_s``). The per-task
overhead is the extra wall time per no-op task of a Ray round trip (one in flight) over a call
in this process. Every set made elsewhere is checked to be byte-identical to the local one.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path

from agents.executors import ExecutorSpec, LocalExecutor, ProcessExecutor, RayExecutor
from agents.simdata.config import SyntheticConfig
from agents.simdata.synthetic import generate

OVERHEAD_TASKS = 200


def _noop(shared, task):
    return task


def _pngs(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*.png"))}


def _fps(config: SyntheticConfig, out_dir: Path, executor) -> float:
    start = time.perf_counter()
    generate(config, out_dir, progress=False, executor=executor)
    return len(config.objects) * config.per_object * config.frames / (time.perf_counter() - start)


def _per_task_s(executor, tasks: int) -> float:
    start = time.perf_counter()
    executor.map(_noop, list(range(tasks)), progress=False)
    return (time.perf_counter() - start) / tasks


def bench_scale(config: SyntheticConfig, ray_address: str | None = None, num_cpus: int = 2,
                work_dir: Path | None = None) -> dict:
    """The figures of ``bench scale`` (JSON-ready); sets are rendered under ``work_dir`` (a
    temporary folder by default, removed afterwards)."""
    with tempfile.TemporaryDirectory(dir=work_dir) as tmp:
        root = Path(tmp)
        local = LocalExecutor()
        local_fps = _fps(config, root / "local", local)
        processes_fps = _fps(config, root / "processes", ProcessExecutor(2))
        started = time.perf_counter()
        spec = ExecutorSpec("ray", address=ray_address, num_cpus=None if ray_address else num_cpus)
        with RayExecutor(spec) as ray_all:
            warm = dataclasses.replace(config, per_object=1, frames=2, objects=config.objects[:2 * ray_all.workers])
            generate(warm, root / "warm-up", progress=False, executor=ray_all)
            ray_start_s = time.perf_counter() - started
            one = RayExecutor(dataclasses.replace(spec, workers=1))
            two = RayExecutor(dataclasses.replace(spec, workers=2))
            ray_1_fps = _fps(config, root / "ray1", one)
            ray_2_fps = _fps(config, root / "ray2", two)
            overhead_s = _per_task_s(one, OVERHEAD_TASKS) - _per_task_s(local, OVERHEAD_TASKS)
            import ray

            nodes = sum(1 for node in ray.nodes() if node["Alive"])
            cluster_cpus = int(ray.cluster_resources().get("CPU", 0))
        reference = _pngs(root / "local")
        identical = all(_pngs(root / name) == reference for name in ("processes", "ray1", "ray2"))
    return {
        "local_fps": round(local_fps, 2),
        "processes_2_workers_fps": round(processes_fps, 2),
        "speedup_2_processes": round(processes_fps / local_fps, 3),
        "ray_1_worker_fps": round(ray_1_fps, 2),
        "ray_2_workers_fps": round(ray_2_fps, 2),
        "speedup_2_workers": round(ray_2_fps / local_fps, 3),
        "task_overhead_ms": round(1000 * overhead_s, 3),
        "frames": len(config.objects) * config.per_object * config.frames,
        "tasks": len(config.objects) * config.per_object,
        "identical_to_local": identical,
        "ray_start_s": round(ray_start_s, 2),
        "ray_address": ray_address or "local Ray started here",
        "ray_nodes": nodes,
        "ray_cpus": cluster_cpus,
        "machine_cpus": os.cpu_count(),
        "load_average_1min_at_end": round(os.getloadavg()[0], 2),
    }
