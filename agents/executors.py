"""The executor seam: run a list of independent tasks in this process or on a Ray cluster.

Every long command (``make-synthetic``, ``evaluate``, ``train-policy --seeds``) describes its
work as a list of small, picklable task descriptions and one module-level function
``fn(shared, task) -> result``; an :class:`Executor` runs them and returns the results in task
order::

    with make_executor(ExecutorSpec("ray", address="auto")) as executor:
        results = executor.map(render_sequence, tasks, shared=config, desc="frames",
                               weights=[frames_left(t) for t in tasks], unit="frame")

- :class:`LocalExecutor` calls ``fn`` in this process, one task after another: the default, and
  it needs no Ray.
- :class:`ProcessExecutor` (``local`` with ``workers`` > 1) runs up to ``workers`` tasks at once
  in fresh worker processes of this machine (the standard library's process pool, spawned, one
  thread each): all cores of one machine without Ray. ``shared`` is sent to each worker once.
- :class:`RayExecutor` submits one Ray task per item (``num_cpus=1``), at most ``workers`` in
  flight. ``shared`` (a look table, CNN weights, a config) is put into Ray's object store once
  and every task receives it from there; a worker process that dies mid-task is replaced and
  its task retried (Ray's ``max_retries``), so task functions must be idempotent (write
  atomically, skip what is already on disk).

Both run the same ``fn`` and show one progress bar over all tasks with the throughput in
``unit``/s. Results depend only on the task description: seeds must come from the task,
never from the worker, the order of completion or the process.

Ray is imported only when a :class:`RayExecutor` starts.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import socket
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from tqdm.auto import tqdm

EXECUTORS = ("local", "ray")
RAY_REQUIREMENT = "ray[default]==2.60.0"
"""What ``make setup`` installs (pinned in pyproject.toml and requirements.lock)."""
TASK_RETRIES = 3
"""Retries of a task whose worker process died (Ray's ``max_retries``)."""


class ExecutorError(ValueError):
    """An executor cannot start (Ray missing, cluster unreachable) or lost a worker process; the
    message says which."""


@dataclasses.dataclass(frozen=True)
class ExecutorSpec:
    """Which executor to use (the CLI's ``--executor``, ``--workers`` and ``--ray-address``)."""

    kind: str = "local"
    """``local`` (this machine: this process, or ``workers`` worker processes) or ``ray``."""
    address: str | None = None
    """Ray cluster to join: None starts a local Ray with this machine's cores; ``auto`` joins the
    cluster running on this machine; ``HOST:PORT`` or ``ray://HOST:PORT`` a remote one."""
    workers: int | None = None
    """At most this many tasks at once. ``local``: None or 1 runs them in this process, more in
    that many worker processes. ``ray``: None means as many as the cluster has CPUs."""
    num_cpus: int | None = None
    """CPUs of a local Ray started here (None: all of this machine's); ignored with ``address``."""

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ValueError(f"unknown executor {self.kind!r}; choose one of {EXECUTORS}")
        if self.kind == "local" and self.address is not None:
            raise ValueError("--ray-address needs --executor ray")
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")


def _progress(total: int, initial: int, desc: str, unit: str, enabled: bool) -> tqdm:
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=not enabled, smoothing=0.1,
                dynamic_ncols=True)


class Executor:
    """Runs ``fn(shared, task)`` for every task; results in task order. A context manager."""

    workers: int = 1

    def map(self, fn: Callable[[Any, Any], Any], tasks: Sequence[Any], shared: Any = None, *,
            desc: str = "tasks", weights: Sequence[int] | None = None, unit: str = "task",
            initial: int = 0, progress: bool = True) -> list:
        """Run every task; the bar counts ``weights[i]`` (default 1) when task i finishes, starting
        at ``initial`` (work already done before this call, e.g. when resuming)."""
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LocalExecutor(Executor):
    """Every task in this process, in order."""

    def map(self, fn, tasks, shared=None, *, desc="tasks", weights=None, unit="task", initial=0, progress=True):
        weights = [1] * len(tasks) if weights is None else list(weights)
        results = []
        with _progress(initial + sum(weights), initial, desc, unit, progress) as bar:
            for task, weight in zip(tasks, weights):
                results.append(fn(shared, task))
                bar.update(weight)
        return results


_worker_shared: Any = None
"""A :class:`ProcessExecutor` worker's copy of ``shared`` (set once, by :func:`_start_worker`)."""


def _start_worker(shared: Any) -> None:
    """Worker initialiser: keep ``shared``; one thread per worker, as a Ray task with one CPU has
    (several workers on the cores of one machine must not each start a thread per core)."""
    global _worker_shared
    _worker_shared = shared
    import cv2

    from models.threads import set_torch_threads

    cv2.setNumThreads(1)
    set_torch_threads(1)


def _run_in_worker(fn: Callable[[Any, Any], Any], task: Any) -> Any:
    return fn(_worker_shared, task)


class ProcessExecutor(Executor):
    """Up to ``workers`` tasks at once in worker processes of this machine; results in task order.

    Workers are spawned (not forked: torch and MuJoCo hold threads and locks a fork would copy
    half-way) for each :meth:`map` and receive ``shared`` once, pickled, in their initialiser, so
    ``fn`` and the tasks must be picklable by reference (module-level functions), as for Ray.
    A failing task stops the map: queued tasks are cancelled and its exception is raised. There
    is no retry (Ray's executor retries a dead worker's task): a worker that dies ends the map with
    an :class:`ExecutorError`; finished tasks' files stay on disk, so a rerun resumes.
    """

    def __init__(self, workers: int) -> None:
        if workers < 2:
            raise ValueError(f"a process pool needs at least 2 workers, got {workers} (1: LocalExecutor)")
        self.workers = workers

    def map(self, fn, tasks, shared=None, *, desc="tasks", weights=None, unit="task", initial=0, progress=True):
        weights = [1] * len(tasks) if weights is None else list(weights)
        results: list = [None] * len(tasks)
        if not tasks:
            return results
        pool = ProcessPoolExecutor(max_workers=min(self.workers, len(tasks)),
                                   mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_start_worker, initargs=(shared,))
        try:
            with _progress(initial + sum(weights), initial, desc, unit, progress) as bar:
                pending = {pool.submit(_run_in_worker, fn, task): index for index, task in enumerate(tasks)}
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        index = pending.pop(future)
                        results[index] = future.result()
                        bar.update(weights[index])
        except BrokenProcessPool as error:
            raise ExecutorError(f"a worker process died ({error}); what finished is on disk: run the "
                                "command again to resume") from None
        except BaseException:
            # a task failed or the run was interrupted: drop the queue and stop the running tasks
            # now, as Ray's executor does, rather than wait for them (the pool has no public kill)
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.terminate()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return results


def _import_ray():
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing phones home unless asked
    try:
        import ray
    except ImportError as error:
        raise ExecutorError(f"--executor ray needs Ray, which is not installed here ({error}); "
                            f"run `make setup` or pip install '{RAY_REQUIREMENT}'") from None
    return ray


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast on a HOST:PORT nobody listens on (ray.init would retry for about a minute)."""
    if address == "auto" or address.startswith(("ray://", "local")):
        target = address.removeprefix("ray://") if address.startswith("ray://") else None
    else:
        target = address
    if target is None:
        return
    host, _, port = target.rpartition(":")
    if not host or not port.isdigit():
        raise ExecutorError(f"--ray-address {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as error:
        raise ExecutorError(f"Ray cluster at {address} is unreachable ({error}); "
                            "start one with `ray start --head` or check --ray-address") from None


def run_task(fn, shared, task):
    """The Ray task: ``fn(shared, task)`` (worker processes show it as ``ray::run_task``)."""
    return fn(shared, task)


class RayExecutor(Executor):
    """One Ray task per item, at most ``workers`` in flight; ``shared`` through the object store once.

    Joins the cluster at ``spec.address``, or starts a local Ray (``spec.num_cpus`` CPUs, no
    dashboard) and shuts it down on close. Inside an already initialised Ray (tests, notebooks)
    it uses that one and leaves it running.
    """

    def __init__(self, spec: ExecutorSpec) -> None:
        ray = _import_ray()
        self._ray = ray
        self._owns = False
        if not ray.is_initialized():
            if spec.address is not None:
                _check_reachable(spec.address)
            try:
                if spec.address is None:
                    # "local": a new Ray of our own, even if another runs on this machine
                    ray.init(address="local", num_cpus=spec.num_cpus, include_dashboard=False, log_to_driver=True)
                else:
                    ray.init(address=spec.address, log_to_driver=True)
            except ConnectionError as error:
                raise ExecutorError(f"cannot join the Ray cluster at {spec.address}: {error} (a cluster with token "
                                    "authentication also needs RAY_AUTH_MODE=token and its token in "
                                    "~/.ray/auth_token or $RAY_AUTH_TOKEN)") from None
            self._owns = True
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = min(spec.workers, cpus) if spec.workers else cpus
        self._remote = ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(run_task)

    def map(self, fn, tasks, shared=None, *, desc="tasks", weights=None, unit="task", initial=0, progress=True):
        ray = self._ray
        weights = [1] * len(tasks) if weights is None else list(weights)
        shared_ref = ray.put(shared)  # once, not once per task
        results: list = [None] * len(tasks)
        pending: dict = {}
        queue = list(range(len(tasks)))
        queue.reverse()
        try:
            with _progress(initial + sum(weights), initial, desc, unit, progress) as bar:
                while queue or pending:
                    while queue and len(pending) < self.workers:
                        index = queue.pop()
                        pending[self._remote.remote(fn, shared_ref, tasks[index])] = index
                    done, _ = ray.wait(list(pending), num_returns=1)
                    for ref in done:
                        index = pending.pop(ref)
                        results[index] = ray.get(ref)
                        bar.update(weights[index])
        finally:
            for ref in pending:  # interrupted or failed: stop the rest (files stay whole: atomic writes)
                ray.cancel(ref, force=True)
        return results

    def close(self) -> None:
        if self._owns:
            self._ray.shutdown()
            self._owns = False


def make_executor(spec: ExecutorSpec | None = None) -> Executor:
    """The executor of ``spec`` (default: local, in this process)."""
    spec = spec or ExecutorSpec()
    if spec.kind == "ray":
        return RayExecutor(spec)
    return ProcessExecutor(spec.workers) if (spec.workers or 1) > 1 else LocalExecutor()
