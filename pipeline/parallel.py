"""Map a function over items with dask, from the ``compute`` params section.

``local`` starts a ``distributed.LocalCluster`` (processes, one thread each), ``synchronous``
runs in-process (debugging), a ``tcp://`` address joins an existing cluster.  Results come back
in item order whatever the scheduling, so outputs never depend on the worker count.  Workers set
``MUJOCO_GL=egl`` and single-threaded BLAS/LLVMpipe before anything imports mujoco.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from tqdm.auto import tqdm

from pipeline.config import ComputeConfig
from pipeline.errors import MvpError

T = TypeVar("T")
R = TypeVar("R")

WORKER_ENV = {
    "MUJOCO_GL": "egl",
    "PYOPENGL_PLATFORM": "egl",
    "LP_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
}


MALLOC_ENV = {
    "MALLOC_TRIM_THRESHOLD_": str(64 << 20),  # glibc: keep up to 64 MB of freed heap
    "MALLOC_MMAP_THRESHOLD_": str(16 << 20),  # mmap only allocations over 16 MB
    "MALLOC_ARENA_MAX": "1",  # tasks run in a worker thread: serve it from the main heap
}


#: what a local worker logs, with a traceback, when its periodic heartbeat races the cluster's
#: close at the end of a map (dask/distributed issues 7105 and 9032; 2 of 4 ``mvp results`` runs
#: in session 32 printed it after succeeding).  That scheduler lives in this process and is
#: closing, so the message tells a user nothing; a task's real failure reaches the caller through
#: its future (docs/architecture.md, "Parallel maps").
HEARTBEAT_AT_CLOSE = "Failed to communicate with scheduler during heartbeat"


class _DropHeartbeatAtClose(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(HEARTBEAT_AT_CLOSE)


def quiet_heartbeat_at_close() -> bool:
    """Drop :data:`HEARTBEAT_AT_CLOSE` from this process's ``distributed.worker`` log (run on each
    local worker; idempotent).  Returns whether the filter is in place."""
    log = logging.getLogger("distributed.worker")
    if not any(isinstance(f, _DropHeartbeatAtClose) for f in log.filters):
        log.addFilter(_DropHeartbeatAtClose())
    return True


#: the logger dask's memory manager warns on when it pauses a worker at
#: ``distributed.worker.memory.pause`` (80 % of its memory limit) and when it resumes it.  A local
#: cluster's ``silence_logs=ERROR`` hides those warnings, and a paused worker runs nothing: the map
#: then waits with no word said (session 36's hang, docs/architecture.md, "Parallel maps").
MEMORY_LOG = "distributed.worker.memory"


class _MemoryHandler(logging.StreamHandler):
    """Prints :data:`MEMORY_LOG`'s warnings to stderr, past the cluster's silenced handlers."""


def warn_memory_pauses() -> bool:
    """Print :data:`MEMORY_LOG`'s warnings from this process (run on each local worker;
    idempotent).  Returns whether the handler is in place."""
    log = logging.getLogger(MEMORY_LOG)
    if not any(isinstance(h, _MemoryHandler) for h in log.handlers):
        handler = _MemoryHandler(sys.stderr)
        handler.setLevel(logging.WARNING)
        handler.setFormatter(
            logging.Formatter("%(asctime)s - %(name)s - %(levelname)s - %(message)s")
        )
        log.addHandler(handler)
    return True


#: seconds with no task finished after which a map asks the scheduler for its workers' state
#: (once per this many seconds while nothing finishes)
STALL_CHECK_S = 30.0
#: seconds between polls of the finished-task queue (``as_completed`` itself polls at 0.1 s)
POLL_S = 0.1


class PauseWatch:
    """Ends a map whose workers are all paused, or gone, for ``limit_s`` with nothing finishing.

    A paused worker (dask's ``distributed.worker.memory.pause``, 80 % of its memory limit) runs
    nothing; if every worker stays paused the map would wait for ever.  Each worker's warning
    reaches stderr (:func:`warn_memory_pauses`, local clusters only), but the caller should not
    have to read logs to learn that its run has stopped: after ``limit_s`` (``compute.
    paused_limit_s``) of all workers paused and no task finished, :meth:`waited` raises one
    :class:`~pipeline.errors.MvpError` that says why and what to change.  A ``tcp://``
    scheduler with no workers left is the same stall (docs/architecture.md, "Parallel maps")."""

    def __init__(
        self,
        client: Any,
        limit_s: float,
        desc: str,
        total: int,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.client = client
        self.limit_s = limit_s
        self.desc = desc
        self.total = total
        self.clock = clock
        self.last_done = self.last_check = clock()
        self.stalled_since: float | None = None
        self.done = 0

    def progressed(self, n: int) -> None:
        self.done += n
        self.last_done = self.clock()
        self.stalled_since = None

    def waited(self) -> None:
        """Call while nothing has finished: asks the scheduler at most every
        :data:`STALL_CHECK_S` seconds, and raises once the workers have all been paused (or
        absent) for ``limit_s``."""
        now = self.clock()
        if now - self.last_done < STALL_CHECK_S or now - self.last_check < STALL_CHECK_S:
            return
        self.last_check = now
        workers = self.client.scheduler_info()["workers"]
        if workers and not all(w.get("status") == "paused" for w in workers.values()):
            self.stalled_since = None
            return
        if self.stalled_since is None:
            self.stalled_since = now
        if now - self.stalled_since < self.limit_s:
            return
        left = f"{self.total - self.done} of {self.total} {self.desc} still to run"
        if not workers:
            raise MvpError(
                f"compute.scheduler: the dask scheduler has had no workers for "
                f"{self.limit_s:.0f} s, with {left}; start workers on it (`dask worker "
                "<address>`) or use compute.scheduler: local"
            )
        mem = [
            f"{w.get('metrics', {}).get('memory', 0) / 2**30:.1f} of "
            f"{(w.get('memory_limit') or 0) / 2**30:.1f} GiB"
            for w in workers.values()
        ]
        raise MvpError(
            f"compute: all {len(workers)} dask workers have been paused for "
            f"{self.limit_s:.0f} s at dask's memory limit ({', '.join(mem)}), with {left}; "
            "run with fewer compute.workers (--workers), or give a tcp:// cluster's workers more "
            "memory (`dask worker --memory-limit`); compute.paused_limit_s sets this wait"
        )


def set_worker_env() -> None:
    """Set the per-process environment (idempotent; call before importing mujoco)."""
    for k, v in WORKER_ENV.items():
        os.environ.setdefault(k, v)


def map_items(
    fn: Callable[..., R],
    items: Sequence[T],
    compute: ComputeConfig,
    desc: str = "items",
    progress: bool = True,
    shared: Any = None,
) -> list[R]:
    """``[fn(x) for x in items]`` on the configured scheduler, with a progress bar.

    ``shared``: one object every item needs (an evaluation's ``Job``), or None.  Given, each call
    is ``fn(shared, x)``, and the object goes to each worker once (``Client.scatter`` with
    ``broadcast=True``), not pickled into every task and unpickled by each: for a trial's Job
    that was 0.45 MB and ~8 ms a task (docs/architecture.md, "Parallel maps").  Tasks must not
    mutate it.

    A task that raises is retried once on another worker (a killed worker's tasks are resubmitted
    by dask itself); a second failure propagates, so no item is ever silently missing.
    """
    items = list(items)
    if compute.scheduler == "synchronous" or len(items) == 0:
        set_worker_env()
        bar = tqdm(items, desc=desc, disable=not progress)
        if shared is None:
            return [fn(x) for x in bar]
        return [fn(shared, x) for x in bar]

    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if compute.scheduler == "local":
        import dask

        # dask's nanny spawns workers with MALLOC_TRIM_THRESHOLD_=65536, and setting any glibc
        # malloc threshold turns its dynamic mmap threshold off: every numpy temporary over
        # 128 kB is then a fresh mmap that page-faults, and the render stage ran 1.7x slower in a
        # worker than in a plain process (measured).  A 16 MB mmap threshold restores it.
        # Tasks run in a worker thread, and a non-main glibc arena grows in heaps of at most
        # 64 MB, so a larger block (Contact-GraspNet's ~70 MB activations) is mapped, faulted
        # in and unmapped on every call whatever the thresholds; one arena serves the thread
        # from the main heap (docs/architecture.md, "Evaluation speed").  glibc reads all
        # three when the interpreter starts, so they go in before the spawn.
        with dask.config.set({"distributed.nanny.pre-spawn-environ": MALLOC_ENV}):
            cluster = LocalCluster(
                n_workers=compute.workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                env=dict(WORKER_ENV),
                silence_logs=logging.ERROR,
            )
        client = Client(cluster)
    else:
        client = Client(compute.scheduler)
    try:
        client.run(set_worker_env)
        if cluster is not None:  # a tcp:// cluster's logs are its owner's
            client.run(quiet_heartbeat_at_close)
            client.run(warn_memory_pauses)
        if shared is None:
            futures = client.map(fn, items, pure=False, retries=1)
        else:
            [common] = client.scatter([shared], broadcast=True, hash=False)
            futures = client.map(fn, [common] * len(items), items, pure=False, retries=1)
            del common  # the tasks hold it now; it goes when the last of them is released
        index = {f.key: i for i, f in enumerate(futures)}
        pending = as_completed(futures)
        # A future the client still holds keeps its task on the worker: the result and the
        # task's own arguments (each item a fresh copy there; ~3 MB for an evaluation trial
        # before its Job became ``shared``).  Held to the end, they grew each worker by
        # gigabytes over a few thousand trials until dask paused it, with nothing logged
        # (docs/architecture.md, "Parallel maps").
        # Each future is dropped once its result is here.
        del futures
        results: list[Any] = [None] * len(items)
        watch = PauseWatch(client, compute.paused_limit_s, desc, len(items))
        with tqdm(total=len(items), desc=desc, disable=not progress) as bar:
            while not pending.is_empty():
                batch = pending.next_batch(block=False)
                if not batch:
                    watch.waited()  # raises if every worker stays paused (class docstring)
                    time.sleep(POLL_S)
                    continue
                for fut in batch:
                    results[index[fut.key]] = fut.result()
                    fut.release()
                watch.progressed(len(batch))
                bar.update(len(batch))
        return results
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
