"""Samples-stage throughput per worker, and whether the loader can feed training.

Run from the repo root: ``python benchmarks/samples.py``.  The last line is a JSON object:

* ``samples_per_s``: :func:`pipeline.dataset.samples.generate_samples` on the default params
  (``params.yaml``), synchronous scheduler = one worker, warm (its pool scene already built);
  ``samples_per_s_cold`` includes building the pool scene, ``pool_build_s`` is that cost;
* ``loader_samples_per_s``: :func:`pipeline.dataset.loader.make_loader` over the produced store
  (train split, shuffled, ``train.batch_size``, ``train.num_workers``), several epochs;
* ``train_samples_per_s``: forward + backward + AdamW step of MVPNet at the default
  ``ModelConfig`` and ``train.batch_size`` on CPU, as :func:`pipeline.training.train_epoch` does;
* ``loader_over_training`` = loader ÷ training (target >= 5: the loader is never the bottleneck).

Optima are synthetic, so the benchmark needs no render/score/optimum run: every similar object's
optimum is the frontal position [0.05, -0.42, 0.12] m (x right, y out of the compartment's
opening, z up, from the object) rotated into the object frame of its resting pose, so that with
the samples' yaw jitter t_best stays admissible.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline import bench

FRONTAL_WORLD_OFFSET = np.array([0.05, -0.42, 0.12])  # m, from the object centre
COUNT = 96
SHARD = 16
MIN_LOADER_S = 3.0
TRAIN_STEPS = 6


def synthetic_optima(params) -> dict:
    from pipeline.geometry import quat_to_matrix
    from pipeline.render import canonical_pose
    from pipeline.sim.catalog import build_catalog

    out = {}
    for o in build_catalog(params.objects):
        if o.group != "similar":
            continue
        q = canonical_pose(o, params.scene, params.camera)[3:]
        p = quat_to_matrix(q).T @ FRONTAL_WORLD_OFFSET  # world offset -> object frame
        out[o.object_id] = {"status": "ok", "position": p.tolist(), "reason": ""}
    return out


def bench_samples(params, optima, tmp: Path) -> tuple[float, float, Path, dict]:
    from pipeline.dataset.samples import generate_samples

    sync = bench.compute_for(1)  # one worker: the per-worker rate
    store = tmp / "samples.zarr"
    t = time.perf_counter()
    summary = generate_samples(params, optima, store, tmp / "summary.json", sync)
    cold = time.perf_counter() - t
    t = time.perf_counter()  # same params: the in-process pool scene is reused
    summary = generate_samples(params, optima, store, tmp / "summary.json", sync)
    warm = time.perf_counter() - t
    return summary["count"] / warm, summary["count"] / cold, store, summary


def bench_loader(params, store: Path) -> float:
    from pipeline.dataset.loader import SamplesDataset, make_loader

    ds = SamplesDataset(store, "train", shuffle=True, buffer=params.train.shuffle_buffer, seed=0)
    n, epoch = 0, 0
    t = time.perf_counter()
    while time.perf_counter() - t < MIN_LOADER_S:
        ds.set_epoch(epoch)
        for batch in make_loader(ds, params.train.batch_size, params.train.num_workers):
            n += len(batch["delta_t"])
        epoch += 1
    return n / (time.perf_counter() - t)


def bench_training(params, store: Path) -> float:
    import torch

    from pipeline.dataset.loader import SamplesDataset, make_loader
    from pipeline.model.loss import mvp_loss
    from pipeline.model.mvpnet import build_model
    from pipeline.training import make_optimizer, model_inputs

    bs = params.train.batch_size
    ds = SamplesDataset(store, "train", shuffle=False)
    batch = next(iter(make_loader(ds, len(ds), 0)))
    reps = -(-bs // len(ds))  # the store is small: tile it up to one full batch
    b = {k: torch.cat([v] * reps)[:bs] for k, v in batch.items()}
    torch.manual_seed(0)
    net = build_model(params.model)
    opt = make_optimizer(net, params.train)
    net.train()

    def step() -> None:
        dt, dq = net(*model_inputs(net, b))
        loss, _ = mvp_loss(dt, dq, b["delta_t"], b["delta_q"], params.train.lambda_rot)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()  # warm-up (allocator, first-call overheads)
    times = []
    for _ in range(TRAIN_STEPS):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    return bs / float(np.median(times))


def main() -> None:
    args = bench.parser(__doc__).parse_args()
    params = bench.load_bench_params(sets=args.set)
    params = params.model_copy(
        update={"samples": params.samples.model_copy(update={"count": COUNT, "shard_size": SHARD})}
    )
    t = time.perf_counter()
    optima = synthetic_optima(params)
    print(f"synthetic optima for {len(optima)} similar objects: {time.perf_counter() - t:.1f} s")
    with tempfile.TemporaryDirectory() as d:
        sps, sps_cold, store, summary = bench_samples(params, optima, Path(d))
        print(f"samples: {sps:.2f}/s warm, {sps_cold:.2f}/s cold; rejected {summary['rejected']}")
        loader = bench_loader(params, store)
        print(f"loader: {loader:.0f} samples/s")
        train = bench_training(params, store)
        print(f"training step: {train:.1f} samples/s (batch {params.train.batch_size})")
    result = {
        "samples_per_s": round(sps, 3),
        "samples_per_s_cold": round(sps_cold, 3),
        "pool_build_s": round(COUNT / sps_cold - COUNT / sps, 2),
        "count": COUNT,
        "loader_samples_per_s": round(loader, 1),
        "train_samples_per_s": round(train, 2),
        "batch_size": params.train.batch_size,
        "loader_over_training": round(loader / train, 2),
        "target_loader_over_training": 5.0,
    }
    bench.emit(result)


if __name__ == "__main__":
    main()
