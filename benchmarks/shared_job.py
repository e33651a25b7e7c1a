"""An evaluation's Job sent once per worker (``map_items(shared=...)``) against inside every task.

Every trial task needs the evaluation's :class:`~pipeline.evaluation.world.Job` (the params, the
catalog and the optima; 0.45 MB pickled for the default).  Until session 40 each task carried
its own copy, which the client pickled and each worker unpickled, task by task.  Now
``map_items`` scatters it to each worker once.  This benchmark builds the default's real Job
(``models/mvpnet.pt`` and ``data/optima.json``, from ``dvc repro``), starts one local cluster,
and maps a task that only reads the Job over ``--tasks`` items through :func:`map_items`, both
ways, in interleaved rounds on that cluster (its start-up is outside the timings):

* ``per_item_over_shared``: the wall time of the map with the Job in every item ÷ with it shared,
  median of the rounds;
* ``per_item_ms_per_task`` / ``shared_ms_per_task``: wall time × workers ÷ tasks (what each task
  costs a worker beyond its own work).

A trial of ``mvp results`` takes about 400 ms of a worker, and the copies overlap with it: on
two local workers ``mvp results`` ran no faster with the Job shared (docs/architecture.md,
"Parallel maps"); what the ratio measures is the traffic a ``tcp://`` cluster saves.  Prints
one JSON line::

    python benchmarks/shared_job.py [--tasks 400] [--workers 2]
"""

from __future__ import annotations

import json
import statistics
import time

from pipeline import bench
from pipeline.config import ComputeConfig
from pipeline.parallel import map_items

ROUNDS = 3


def _read_shared(job, item: int) -> int:
    return len(job.objects) + item


def _read_item(item: tuple) -> int:
    return _read_shared(*item)


def main() -> None:
    ap = bench.parser(__doc__, workers=2)
    ap.add_argument("--tasks", type=int, default=400, help="tasks per map")
    args = ap.parse_args()
    from dask.distributed import LocalCluster

    from pipeline.evaluation.run import prepare_job

    params = bench.load_bench_params(sets=args.set)
    with open("data/optima.json") as f:
        optima = json.load(f)
    job = prepare_job(params, "models/mvpnet.pt", optima, ".", None, True, ("initial",))
    items = list(range(args.tasks))
    want = [len(job.objects) + i for i in items]
    with LocalCluster(
        n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        compute = ComputeConfig(scheduler=cluster.scheduler_address, workers=args.workers)
        per_item, shared = [], []
        for _ in range(ROUNDS):
            t = time.perf_counter()
            got = map_items(_read_item, [(job, i) for i in items], compute, progress=False)
            per_item.append(time.perf_counter() - t)
            assert got == want
            t = time.perf_counter()
            got = map_items(_read_shared, items, compute, progress=False, shared=job)
            shared.append(time.perf_counter() - t)
            assert got == want
    a, b = statistics.median(per_item), statistics.median(shared)
    bench.emit(
        {
            "per_item_over_shared": round(a / b, 2),
            "per_item_ms_per_task": round(1e3 * a * args.workers / args.tasks, 2),
            "shared_ms_per_task": round(1e3 * b * args.workers / args.tasks, 2),
            "tasks": args.tasks,
            "workers": args.workers,
            "rounds": ROUNDS,
        }
    )


if __name__ == "__main__":
    main()
