"""pipeline.parallel: the local cluster's workers get the environment its comments promise."""

from __future__ import annotations

import os

from pipeline.config import ComputeConfig
from pipeline.parallel import MALLOC_ENV, WORKER_ENV, map_items


def _env_and_pid(key: str) -> tuple[str | None, int]:
    return os.environ.get(key), os.getpid()


def test_local_workers_start_with_the_worker_and_malloc_environment():
    """glibc reads MALLOC_* once, at start-up: they must be in the worker's environment from
    its spawn (dask's pre-spawn-environ), not set by a task afterwards; results in item order."""
    keys = sorted(WORKER_ENV | MALLOC_ENV)
    got = map_items(_env_and_pid, keys, ComputeConfig(scheduler="local", workers=2), progress=False)
    assert [v for v, _ in got] == [(WORKER_ENV | MALLOC_ENV)[k] for k in keys]
    assert MALLOC_ENV["MALLOC_ARENA_MAX"] == "1"
    assert os.getpid() not in {pid for _, pid in got}, "the tasks ran in this process"


def test_synchronous_runs_in_process_in_order():
    got = map_items(_env_and_pid, ["MUJOCO_GL"] * 3, ComputeConfig(scheduler="synchronous"))
    assert got == [("egl", os.getpid())] * 3


def _worker_log_filters() -> list[str]:
    import logging

    return [type(f).__name__ for f in logging.getLogger("distributed.worker").filters]


def test_local_workers_drop_the_heartbeat_that_races_the_close():
    """The one record dask logs when a worker's heartbeat meets the closing scheduler."""
    got = map_items(
        lambda _: _worker_log_filters(),
        [0, 1],
        ComputeConfig(scheduler="local", workers=2),
        progress=False,
    )
    assert all("_DropHeartbeatAtClose" in names for names in got)


def test_the_close_filter_drops_only_the_heartbeat_message(caplog):
    import logging

    from pipeline.parallel import HEARTBEAT_AT_CLOSE, quiet_heartbeat_at_close

    log = logging.getLogger("distributed.worker")
    before = list(log.filters)
    try:
        assert quiet_heartbeat_at_close() and quiet_heartbeat_at_close()  # idempotent
        assert len(log.filters) == len(before) + 1
        with caplog.at_level(logging.INFO, logger="distributed.worker"):
            log.error(HEARTBEAT_AT_CLOSE + ".")
            log.error("Unexpected exception during heartbeat. Closing worker.")
            log.warning("Compute Failed")
        assert [r.getMessage() for r in caplog.records] == [
            "Unexpected exception during heartbeat. Closing worker.",
            "Compute Failed",
        ]
    finally:
        log.filters[:] = before


def _tasks_held(item: tuple) -> int:
    """How many tasks the worker running this one still holds (its own included)."""
    import time

    from distributed import get_worker

    # a task's length, so the client's releases keep up as in a real stage (whose tasks take
    # seconds); at 0.02 s one run of make test-fast saw 16 held (session 46)
    time.sleep(0.05)
    return len(get_worker().state.tasks)


def test_local_workers_forget_each_task_once_its_result_is_back():
    """A finished task the client still refers to stays on its worker with its arguments. An
    evaluation's trial carries its ~3 MB job, so 4000 trials per group grew each worker to
    9.9 GB until dask paused it (session 36). The map drops each future as its result arrives."""
    payload = bytes(256 * 1024)  # the same object in every item, a copy of it on the worker each
    items = [(payload, i) for i in range(120)]
    got = map_items(_tasks_held, items, ComputeConfig(scheduler="local", workers=2), progress=False)
    assert len(got) == 120
    assert max(got[-40:]) <= 10, got  # holding every finished task: 60 by the end


def _log_memory_pause(_: int) -> int:
    """Log what dask's memory manager logs when it pauses this worker; returns the pid."""
    import logging

    from pipeline.parallel import MEMORY_LOG

    logging.getLogger(MEMORY_LOG).warning(
        "Worker is at 81%% memory usage. Pausing worker.  Process memory: %s", "9.9 GiB"
    )
    return os.getpid()


def test_local_workers_print_a_memory_pause(capfd):
    """A paused worker runs nothing, so the map waits. The local cluster silences its workers'
    logs below ERROR; the pause warning must still reach the terminal (session 36's silent hang)."""
    got = map_items(
        _log_memory_pause, [0, 1], ComputeConfig(scheduler="local", workers=2), progress=False
    )
    err = capfd.readouterr().err
    assert os.getpid() not in got, "the warning was logged in this process, not a worker"
    assert "distributed.worker.memory - WARNING - Worker is at 81% memory usage. Pausing" in err, (
        err
    )


def test_the_memory_handler_is_added_once():
    import logging

    from pipeline.parallel import MEMORY_LOG, _MemoryHandler, warn_memory_pauses

    log = logging.getLogger(MEMORY_LOG)
    before = list(log.handlers)
    try:
        assert warn_memory_pauses() and warn_memory_pauses()  # idempotent
        added = [h for h in log.handlers if h not in before]
        assert len(added) == 1 and isinstance(added[0], _MemoryHandler)
        assert added[0].level == logging.WARNING
    finally:
        log.handlers[:] = before


def _sleep_a_little(i: int) -> int:
    import time

    time.sleep(0.05)
    return i


def test_a_map_whose_workers_all_stay_paused_stops_with_one_error(monkeypatch):
    """Session 36's hang, from the client's side: a worker paused at its memory limit runs
    nothing. A cluster whose one worker pauses at once (a 200 MB limit, paused at 20 %) must end
    the map with an error naming the pause and the remedy, not wait for ever."""
    import dask
    import pytest
    from dask.distributed import LocalCluster

    import pipeline.parallel as par
    from pipeline.errors import MvpError

    monkeypatch.setattr(par, "STALL_CHECK_S", 0.2)
    with dask.config.set({"distributed.worker.memory.pause": 0.2}):
        cluster = LocalCluster(
            n_workers=1,
            threads_per_worker=1,
            processes=True,
            memory_limit="200MB",
            dashboard_address=None,
        )
    try:
        compute = ComputeConfig(scheduler=cluster.scheduler_address, paused_limit_s=1.0)
        with pytest.raises(MvpError) as err:
            map_items(_sleep_a_little, list(range(200)), compute, desc="trials", progress=False)
    finally:
        cluster.close()
    msg = str(err.value)
    assert "all 1 dask workers have been paused for 1 s" in msg, msg
    assert "of 200 trials still to run" in msg and "fewer compute.workers" in msg, msg


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class _Scheduler:
    def __init__(self, statuses: list[str]) -> None:
        self.statuses, self.asked = statuses, 0

    def scheduler_info(self) -> dict:
        self.asked += 1
        w = {"metrics": {"memory": 8 * 2**30}, "memory_limit": 10 * 2**30}
        return {"workers": {f"tcp://w{i}": {**w, "status": s} for i, s in enumerate(self.statuses)}}


def test_the_pause_watch_waits_out_its_limit_and_forgives_progress():
    import pytest

    from pipeline.errors import MvpError
    from pipeline.parallel import STALL_CHECK_S, PauseWatch

    clock, sched = _Clock(), _Scheduler(["paused", "paused"])
    watch = PauseWatch(sched, 300.0, "trials", 10, clock)
    clock.t = STALL_CHECK_S - 1
    watch.waited()
    assert sched.asked == 0  # a task finished less than STALL_CHECK_S ago: nothing asked
    clock.t = STALL_CHECK_S
    watch.waited()  # the pause starts counting here
    clock.t += 299
    watch.waited()
    watch.progressed(3)  # a task finished: the workers are not stuck
    clock.t += 299
    watch.waited()  # paused again since the last check, not yet for 300 s
    clock.t += STALL_CHECK_S
    watch.waited()
    sched.statuses = ["paused", "running"]  # one worker resumed: the wait restarts
    clock.t += 400
    watch.waited()
    sched.statuses = ["paused", "paused"]
    clock.t += STALL_CHECK_S
    watch.waited()
    clock.t += 300
    with pytest.raises(MvpError, match=r"all 2 dask workers .* 8\.0 of 10\.0 GiB.* 7 of 10 trials"):
        watch.waited()


def test_the_pause_watch_names_a_scheduler_without_workers():
    import pytest

    from pipeline.errors import MvpError
    from pipeline.parallel import STALL_CHECK_S, PauseWatch

    clock, sched = _Clock(), _Scheduler([])
    watch = PauseWatch(sched, 60.0, "views", 4, clock)
    clock.t = STALL_CHECK_S
    watch.waited()
    clock.t += 60
    with pytest.raises(MvpError, match=r"no workers for 60 s, with 4 of 4 views still to run"):
        watch.waited()


#: how many times this process has unpickled a _Counted (one per copy a worker received)
_UNPICKLED = {"n": 0}


def _rebuild(blob: bytes) -> _Counted:
    _UNPICKLED["n"] += 1
    return _Counted(blob)


class _Counted:
    """A payload that counts its unpickling in the process that receives it."""

    def __init__(self, blob: bytes) -> None:
        self.blob = blob

    def __reduce__(self):
        return _rebuild, (self.blob,)


def _copies_here(shared: _Counted, item: int) -> tuple[int, int, int, int]:
    """(item, payload size, copies this process has unpickled, pid)."""
    return item, len(shared.blob), _UNPICKLED["n"], os.getpid()


def _copies_in_item(item: tuple[_Counted, int]) -> tuple[int, int, int, int]:
    return _copies_here(item[0], item[1])


def test_shared_object_reaches_each_worker_once():
    """map_items(shared=...) sends an evaluation's Job once per worker, not inside every task:
    the workers unpickle it once each, against once per task when each item carries it."""
    payload = _Counted(bytes(64 * 1024))
    compute = ComputeConfig(scheduler="local", workers=2)
    got = map_items(_copies_here, list(range(40)), compute, progress=False, shared=payload)
    assert [g[0] for g in got] == list(range(40)) and {g[1] for g in got} == {64 * 1024}
    assert os.getpid() not in {g[3] for g in got}
    per_worker = {}
    for _, _, n, pid in got:
        per_worker[pid] = max(per_worker.get(pid, 0), n)
    assert set(per_worker.values()) == {1}, per_worker
    # the same payload inside each item: a copy per task
    items = [(payload, i) for i in range(40)]
    got = map_items(_copies_in_item, items, compute, progress=False)
    assert sum(max(n for _, _, n, p in got if p == pid) for pid in {g[3] for g in got}) == 40


def test_shared_object_in_process_in_order():
    got = map_items(
        _copies_here, [3, 1, 2], ComputeConfig(scheduler="synchronous"), shared=_Counted(b"ab")
    )
    assert [(i, size, pid) for i, size, _, pid in got] == [(i, 2, os.getpid()) for i in (3, 1, 2)]
