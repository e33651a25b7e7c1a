"""The decision's index kernels against their baselines, in one process, interleaved rounds.

* ``fps_over_fpsample``: fpsample's exact ``fps_sampling`` ÷ :func:`farthest_point_sample`
  (the same sequence, asserted) for 1024 -> 128 and 128 -> 32 points;
* ``ball_over_unpruned``: the ball query with block pruning switched off ÷ with it, at the
  first level (1024 points, 128 centres, the same answer, asserted).

The cloud: :func:`pipeline.bench.plate_observation`'s plate, back-projected, FPS to
``samples.n_points`` as in preprocessing, centred and scaled as in the network.  One torch
thread, as a decision.  Prints one JSON line::

    python benchmarks/index_ops.py
"""

from __future__ import annotations

import statistics
import time

import fpsample
import numpy as np
import torch

from pipeline import bench
from pipeline.inference import preprocess
from pipeline.model import pointnet2

ROUNDS, REPS = 7, 300


def timed(fn) -> float:
    for _ in range(20):
        fn()
    t = time.perf_counter()
    for _ in range(REPS):
        fn()
    return (time.perf_counter() - t) / REPS * 1e6  # µs


def main() -> None:
    bench.parser(__doc__, sets=False).parse_args()  # --help; no options
    torch.set_num_threads(1)
    params = bench.load_bench_params()
    s = params.samples
    mask, depth, intrinsics = bench.plate_observation(params)
    _, p = preprocess(
        mask, depth=depth, intrinsics=intrinsics, n_points=s.n_points, mask_size=s.mask_size
    )
    xyz = torch.from_numpy(p)[None]
    xyz = (xyz - xyz.mean(1, keepdim=True)) / pointnet2.POINT_SCALE_M
    c1 = pointnet2.gather_points(xyz, pointnet2.farthest_point_sample(xyz, 128))
    x_np, c1_np = xyz[0].numpy(), c1[0].numpy()
    assert np.array_equal(
        pointnet2.farthest_point_sample(xyz, 128)[0].numpy(),
        fpsample.fps_sampling(x_np, 128, start_idx=0),
    )
    assert np.array_equal(
        pointnet2.farthest_point_sample(c1, 32)[0].numpy(),
        fpsample.fps_sampling(c1_np, 32, start_idx=0),
    )

    def unpruned():
        keep = pointnet2.BALL_PRUNE_MIN_POINTS
        pointnet2.BALL_PRUNE_MIN_POINTS = 10**9
        try:
            return pointnet2.ball_query(xyz, c1, 0.2, 16)
        finally:
            pointnet2.BALL_PRUNE_MIN_POINTS = keep

    assert torch.equal(unpruned(), pointnet2.ball_query(xyz, c1, 0.2, 16))
    cases = {
        "fps_1024_128": (
            lambda: fpsample.fps_sampling(x_np, 128, start_idx=0),
            lambda: pointnet2.farthest_point_sample(xyz, 128),
        ),
        "fps_128_32": (
            lambda: fpsample.fps_sampling(c1_np, 32, start_idx=0),
            lambda: pointnet2.farthest_point_sample(c1, 32),
        ),
        "ball_1024_128": (unpruned, lambda: pointnet2.ball_query(xyz, c1, 0.2, 16)),
    }
    out: dict = {"points": int(xyz.shape[1])}
    for name, (base, ours) in cases.items():
        b, o = [], []
        for _ in range(ROUNDS):
            b.append(timed(base))
            o.append(timed(ours))
        out[f"{name}_us"] = round(statistics.median(o), 1)
        out[f"{name}_baseline_us"] = round(statistics.median(b), 1)
        out[f"{name}_ratio"] = round(statistics.median(b) / statistics.median(o), 2)
    out["fps_over_fpsample"] = out["fps_1024_128_ratio"]
    out["ball_over_unpruned"] = out["ball_1024_128_ratio"]
    bench.emit(out)


if __name__ == "__main__":
    main()
