"""Where the tile tasks run: in this process, or on Dask (a local cluster or a scheduler).

Tasks already stored under the run's fingerprint are not run again. On Dask, a task is
retried when it raises and re-run elsewhere when its worker dies (Dask's
``allowed-failures``); a tile whose workers keep dying (out of memory) is estimated again in
halves (:mod:`.split`); a tile that still fails is recorded as failed and the run goes on.
The kernel's out-of-memory killer is steered to the workers, not this process
(:mod:`.expendable`).
"""

from __future__ import annotations

import logging
import os
from typing import Callable

import numpy as np

from ..errors import output_fault
from .split import join_parts, split_task, task_name
from .tasks import TileTask, run_task, stored_record

OnDone = Callable[[TileTask, dict], None]
#: A local cluster's further attempts of a task whose worker died, before it is halved.
ALLOWED_FAILURES = 1


class TileProgress:
    """Counts tiles done, running and failed, and estimates the time left."""

    def __init__(self, total: int, parallel: int, progress) -> None:
        self.total, self.parallel = total, max(1, parallel)
        self.progress = progress
        self.done = self.failed = 0
        self.durations: list[float] = []

    def text(self) -> str:
        left = self.total - self.done - self.failed
        running = min(self.parallel, left)
        eta = ""
        if self.durations and left:
            per = float(np.mean(self.durations)) / self.parallel
            eta = f", about {per * left / 60:.1f} min left"
        return (f"tiles {self.done}/{self.total} done, {running} running, "
                f"{self.failed} failed{eta}")

    def finished(self, rec: dict, seconds: float | None) -> None:
        if rec.get("status") == "failed":
            self.failed += 1
        else:
            self.done += 1
            if seconds is not None and not rec.get("resumed"):
                self.durations.append(seconds)
        self.progress(self.text(), (self.done + self.failed) / max(self.total, 1))


#: This process's OpenMP thread count, read before any Dask nanny rewrites the variable.
_OMP = os.environ.get("OMP_NUM_THREADS") or str(os.cpu_count() or 1)


#: How idle OpenMP threads wait (``dvf_geo`` sets PASSIVE unless told otherwise): workers
#: share the cores, and spinning threads would take them from each other.
_WAIT = os.environ.get("OMP_WAIT_POLICY", "PASSIVE")


def omp_threads() -> str:
    """The OpenMP thread count of this process (``OMP_NUM_THREADS`` or the cores)."""
    return _OMP


def local_cluster(workers: int, memory_limit: str = "auto"):
    """A local Dask cluster of single-threaded worker processes whose OpenMP thread count is
    this process's. A task whose worker dies is tried on another worker once
    (:data:`ALLOWED_FAILURES`); if that one dies too, the tile is halved (:mod:`.split`).

    Cut pursuit splits its work by OpenMP thread, so the partition depends on their number:
    with the same count, a Dask run equals the sequential one. (Dask's nanny sets
    ``OMP_NUM_THREADS=1`` for workers, and in this process too, unless told otherwise.)
    """
    import dask
    from dask.distributed import LocalCluster

    # a worker holds only the task it runs (saturation 1): a worker that dies then counts
    # against that task alone, not against the tiles queued behind it
    env = {"OMP_NUM_THREADS": _OMP, "OMP_WAIT_POLICY": _WAIT}
    with dask.config.set({**{f"distributed.nanny.pre-spawn-environ.{k}": v
                             for k, v in env.items()},
                          "distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
                          "distributed.scheduler.worker-saturation": 1.0}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            memory_limit=memory_limit, dashboard_address=":0",
                            silence_logs=logging.ERROR, env=env)


def connect(workers: int | None, scheduler: str | None, memory_limit: str = "auto"):
    """A Dask client of the scheduler, or of a new :func:`local_cluster` of ``workers``
    (returned too, to close; None for a scheduler), whose workers the kernel's
    out-of-memory killer takes before this process (:mod:`.expendable`)."""
    from dask.distributed import Client

    from .expendable import ExpendableWorker

    cluster = local_cluster(workers, memory_limit) if scheduler is None else None
    client = Client(cluster if cluster is not None else scheduler)
    try:
        client.register_plugin(ExpendableWorker())
    except BaseException:
        client.close()
        if cluster is not None:
            cluster.close()
        raise
    return client, cluster


def _seconds(rec: dict) -> float | None:
    return rec.get("timings_s", {}).get("total")


def _stop_on_output_fault(exc: BaseException, task: TileTask) -> None:
    """A tile that cannot write its result stops the run: the next ones could not either."""
    fault = output_fault(exc, os.path.dirname(task.work))
    if fault is not None:
        raise fault from None


def _killed(exc: BaseException) -> bool:
    """Whether a task failed because its worker process died (Dask's KilledWorker)."""
    return type(exc).__name__ == "KilledWorker"


def _failed(exc: BaseException) -> dict:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return {"status": "failed", "error": f"{type(exc).__name__}: {text[:300]}"}


def execute(tasks: list[TileTask], on_done: OnDone, progress=None, log=print,
            workers: int | None = None, scheduler: str | None = None,
            memory_limit: str = "auto", retries: int = 2) -> dict:
    """Run the tile tasks; call ``on_done(task, record)`` as each finishes.

    Parameters
    ----------
    tasks
        The run's tile tasks.
    on_done
        Called in this process for every tile (stored, finished or failed).
    progress, log
        ``progress(text, fraction)`` and a one-line message sink.
    workers
        Run on a local Dask cluster of this many worker processes (one thread each).
    scheduler
        Address of an existing Dask scheduler (its workers need dvf-geo installed and the
        inputs and output folder on shared storage).
    memory_limit
        Memory limit of each local worker (Dask's syntax: ``"4GB"``, ``"auto"``).
    retries
        Further attempts of a task that raised.

    Returns
    -------
    dict
        How the tasks ran (``executor``, ``workers``, ``dashboard``, ``failed``).
    """
    progress = progress or (lambda s, f: None)
    todo = []
    tracker = TileProgress(len(tasks), workers or 1, progress)
    for task in tasks:
        rec = stored_record(task, log)
        if rec is None:
            todo.append(task)
        else:
            on_done(task, rec)
            tracker.finished(rec, None)
    if workers is None and scheduler is None:
        for task in todo:
            base = (tracker.done + tracker.failed) / max(len(tasks), 1)
            step = lambda s, f, b=base: progress(   # noqa: E731
                f"{tracker.text()}: tile {task.tile.index} {s}", b + f / max(len(tasks), 1))
            try:
                rec = run_task(task, step)
            except Exception as exc:  # recorded; the other tiles go on
                if os.environ.get("DVFGEO_DEBUG"):
                    raise
                _stop_on_output_fault(exc, task)
                rec = _failed(exc)
            on_done(task, rec)
            tracker.finished(rec, _seconds(rec))
        return {"executor": "sequential", "omp_threads": omp_threads(),
                "failed": tracker.failed}
    return _dask(todo, on_done, tracker, log, workers, scheduler, memory_limit, retries)


def _dask(todo: list[TileTask], on_done: OnDone, tracker: TileProgress, log,
          workers: int | None, scheduler: str | None, memory_limit: str, retries: int) -> dict:
    from dask.distributed import as_completed

    omp = omp_threads()
    client, cluster = connect(workers, scheduler, memory_limit)
    try:
        n = len(client.scheduler_info()["workers"])
        tracker.parallel = max(1, n)
        log(f"Dask: {n} worker(s), dashboard {client.dashboard_link}")
        futures, parents = {}, {}
        pending = as_completed()

        def submit(task: TileTask, parent=None) -> None:
            key = f"dvfgeo-tile-{task_name(task)}-{task.fingerprint}"
            fut = client.submit(run_task, task, key=key, retries=retries, pure=False)
            futures[fut], parents[fut] = task, parent
            pending.add(fut)

        for task in todo:
            submit(task)
        split = 0
        for fut in pending:
            task, parent = futures.pop(fut), parents.pop(fut)
            try:
                rec = fut.result()
            except Exception as exc:  # after Dask's retries: recorded, the run goes on
                _stop_on_output_fault(exc, task)
                parts = split_task(task) if _killed(exc) else None
                if parts is not None:    # its worker died (out of memory?): halve it
                    log(f"tile {task_name(task)}: its worker was killed (out of memory?); "
                        "retrying it in 2 parts")
                    split += 1
                    group = {"task": task, "parent": parent, "parts": parts, "records": {}}
                    for part in parts:
                        submit(part, group)
                    fut.release()
                    continue
                rec = _failed(exc)
            fut.release()
            while parent is not None:    # a part: join its tile once all parts are in
                parent["records"][task.tile.index] = rec
                if len(parent["records"]) < len(parent["parts"]):
                    break
                task = parent["task"]
                try:
                    rec = join_parts(task, parent["parts"], [
                        parent["records"][p.tile.index] for p in parent["parts"]])
                except Exception as exc:  # noqa: BLE001 - the tile fails, the run goes on
                    _stop_on_output_fault(exc, task)
                    rec = _failed(exc)
                parent = parent["parent"]
            else:
                on_done(task, rec)
                tracker.finished(rec, _seconds(rec))
        return {"executor": "dask", "scheduler": scheduler or "local", "workers": n,
                "omp_threads": omp if cluster is not None else None,
                "dashboard": client.dashboard_link, "failed": tracker.failed,
                "tiles_split": split}
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
