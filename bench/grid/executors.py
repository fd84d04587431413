"""Executors: map a function over plain-dict tasks, yielding ``(task, result, error)`` as each
finishes; a failed task yields its exception, so the other tasks go on. ``local`` runs them in
spawned processes, ``ray`` as Ray tasks; both take each next task from a lazy ``tasks`` only
when a worker is free for it (``time_budget.feed`` chooses it then)."""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from roadmimic.bench.grid.provenance import REPO
from roadmimic.core import outputs
from roadmimic.core.userinput import InputError, Problem

Outcome = tuple[dict, Any, BaseException | None]


def local_executor(fn: Callable[[dict], Any], tasks: Iterable[dict], workers: int
                   ) -> Iterator[Outcome]:
    """Spawned processes: each has its own simulator (libsumo allows one per process), and
    dies with the driver. A task is taken from ``tasks`` when a worker is free for it (at most
    ``workers`` at once), so a lazy ``tasks`` chooses each next one then (``time_budget.feed``)."""
    ctx = multiprocessing.get_context("spawn")
    feed = iter(tasks)
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                                initializer=outputs.die_with_parent,
                                                initargs=(os.getpid(),)) as pool:
        running: dict[concurrent.futures.Future, dict] = {}
        while True:
            while len(running) < workers and (task := next(feed, None)) is not None:
                running[pool.submit(fn, task)] = task
            if not running:
                return
            done, _ = concurrent.futures.wait(running,
                                              return_when=concurrent.futures.FIRST_COMPLETED)
            for fut in done:
                error = fut.exception()
                yield running.pop(fut), None if error else fut.result(), error


def ray_executor(fn: Callable[[dict], Any], tasks: Iterable[dict], workers: int,
                 address: str | None = None) -> Iterator[Outcome]:
    """A Ray task per item on ``ray.init(address)``; a local cluster of ``workers`` CPUs when no
    address is given. Each task asks for one CPU; at most as many are submitted at once as
    there are CPUs (``workers`` on a local cluster, all of a cluster's), each taken from
    ``tasks`` when one ends, as ``local_executor`` takes them."""
    import ray

    started = not ray.is_initialized()
    scratch = None
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            # a local cluster keeps its session files in our scratch, not in /tmp/ray; a short
            # path, as Ray's sockets live there
            scratch = outputs.scratch_dir("r", short=True)
            # the working directory too: a submission's module:Class may live there
            path = os.pathsep.join([str(REPO), os.getcwd()])
            env = {"PYTHONPATH": path}
            if outputs.SCRATCH_ENV in os.environ:
                env[outputs.SCRATCH_ENV] = os.environ[outputs.SCRATCH_ENV]
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     runtime_env={"env_vars": env}, _temp_dir=str(scratch.resolve()))
    try:
        remote = ray.remote(num_cpus=1)(fn)
        slots = workers if scratch is not None else max(
            workers, int(ray.cluster_resources().get("CPU", 1)))
        feed = iter(tasks)
        pending: dict[Any, dict] = {}
        while True:
            while len(pending) < slots and (task := next(feed, None)) is not None:
                pending[remote.remote(task)] = task
            if not pending:
                break
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                task = pending.pop(ref)
                try:
                    yield task, ray.get(ref), None
                except ray.exceptions.RayTaskError as err:
                    yield task, None, err
    finally:
        if started:
            ray.shutdown()
        if scratch is not None:
            outputs.release_scratch(scratch)


def executor_for(name: str, workers: int, address: str | None = None
                 ) -> Callable[[Callable, Iterable[dict]], Iterator[Outcome]]:
    """The executor called ``name`` (``local`` or ``ray``), as ``run(fn, tasks)``."""
    if name == "local":
        return lambda fn, tasks: local_executor(fn, tasks, workers)
    if name == "ray":
        return lambda fn, tasks: ray_executor(fn, tasks, workers, address)
    raise InputError(Problem(f"unknown executor {name!r} (local, ray)", "executor"))
