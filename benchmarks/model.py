"""MVPNet's one-shot decision vs the oracle search it replaces, and training throughput.

Run from the repo root: ``python benchmarks/model.py``.  CPU, default ``ModelConfig``.

* ``decision_ms``: preprocessing (mask resize, FPS to ``samples.n_points``) of one rendered
  observation + one forward pass at batch 1 of the network as ``load_model`` returns it
  (``MVPNet.for_inference``, traced for decisions by ``pipeline.model.traced``), median of
  repeats; ``decision_ms_eager`` the same with the untraced inference copy, and
  ``decision_eager_over_traced`` their ratio, both timed in this run.
* ``train_samples_per_s``: forward + backward + AdamW step at batch ``train.batch_size`` on
  synthetic inputs of the default shapes (the data loader is not included), with the point
  encoders' training-mode BatchNorm paths of :mod:`pipeline.model.pointnet2`;
  ``train_samples_per_s_plain_bn`` the same step with torch's own BatchNorm over every grouped
  row (:func:`~pipeline.model.pointnet2.plain_batchnorm`, the reference), timed interleaved
  with it in this run, and ``train_fused_over_plain`` their ratio.
  ``train_samples_per_s_torch_max`` the same step with torch's ``max(dim=2)`` over a ball's
  neighbours instead of the compiled one (:func:`~pipeline.model.pointnet2.torch_argmax`, the
  reference: the same weights bit for bit), interleaved too, and ``train_max_compiled_over_torch``
  their ratio; ``train_samples_per_s_torch_grouped_sum`` and
  ``train_grouped_sum_compiled_over_torch`` the same for the grouped sum's gradient taken by
  autograd through ``index_select`` (:func:`~pipeline.model.pointnet2.torch_grouped_sum`, the
  reference, also bit for bit).  The paths are timed in paired rounds, a block of steps of each
  per round (:func:`train_throughput`), and each ratio is the median of its rounds' ratios: the
  host's drift, which moves a whole round, cancels.
* ``train_batch_over_default``: samples/s of the same step at batch ``BATCH_ALT`` over
  batch ``train.batch_size``, in paired rounds of their own (:func:`batch_throughput`): whether a
  larger batch would buy more sample passes per second on this machine.
* ``train_flops_over_matmul``: the training step's achieved model FLOP/s ÷ the FLOP/s of a bare
  ``torch.matmul`` loop (float32, ``MATMUL_N``², same threads), timed in the same rounds; how close
  training is to what the machine's BLAS delivers (target >= 0.25).  The model's FLOPs are
  counted once with ``torch.utils.flop_counter.FlopCounterMode`` (matmuls, convolutions and
  attention, forward and backward) on the plain-BatchNorm step, as MFU counts a model's FLOPs
  and not its implementation's: the fused step adds small Gram products for its BatchNorm
  statistics (``train_step_gflop_executed``), which are not credited.  ``train_top_ops`` names
  the ops that take the step's time (``torch.profiler``, self CPU time), which is where the rest
  goes.
* ``oracle_over_oneshot``: the oracle (render and score ``evaluate.oracle_views`` candidate views
  of the real scene with ``scoring.quality``) ÷ ``decision_ms``, measured in this run
  (target >= 100).

The last stdout line is one JSON object.
"""

from __future__ import annotations

import contextlib
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from pipeline import bench
from pipeline.config import Params
from pipeline.geometry import look_at, matrix_to_quat
from pipeline.inference import preprocess, trace_for_decisions
from pipeline.model.loss import mvp_loss
from pipeline.model.mvpnet import build_model, count_parameters
from pipeline.model.pointnet2 import plain_batchnorm, torch_argmax, torch_grouped_sum
from pipeline.training import make_optimizer

HALF = np.array([0.025, 0.04, 0.03])  # oracle scene: a box, half extents in metres
TRAIN_ROUNDS = 10  # paired rounds: a block of each TRAIN_PATHS entry and a matmul loop
TRAIN_BLOCK = 2  # timed steps per path and round, after one untimed
MATMUL_N = 512  # the bare loop's square matmul (float32)
MATMUL_REPS = 40
MATMUL_ROUND_REPS = 10  # the matmul loop inside each training round (about 30 ms)
BATCH_ALT = 64  # the batch size timed against train.batch_size (train_batch_over_default)
BATCH_ROUNDS = 8
DECISIONS = 10


def box_object(tmp: Path, params: Params):
    from pipeline.sim.catalog import make_object

    path = bench.write_box(tmp, HALF)
    return make_object(path, "box.obj", 1.0, "similar", params.objects)


def oracle(params: Params) -> tuple[float, dict, list]:
    """Seconds to render + score ``evaluate.oracle_views`` views; one observation for the model."""
    from pipeline.quality import StoredView, get_quality
    from pipeline.render import ViewRenderer, canonical_pose, split_observation
    from pipeline.sim.camera import Intrinsics
    from pipeline.sim.layout import Layout
    from pipeline.sim.scene import Placement, build_spec, object_geom_ids
    from pipeline.views import camera_poses, sample_positions

    quality = get_quality(params.scoring.quality, params)
    with tempfile.TemporaryDirectory() as tmp:
        obj = box_object(Path(tmp), params)
        pose = canonical_pose(obj, params.scene, params.camera)
        lay = Layout.from_config(params.scene)
        rng = np.random.default_rng(0)
        n = params.evaluate.oracle_views
        poses = camera_poses(sample_positions(n, pose[:3], params.views, lay, rng), pose[:3])
        model = build_spec(
            params.scene, params.camera, [Placement(obj, pose[:3], pose[3:])]
        ).compile()
        K = Intrinsics.from_config(params.camera)
        geoms = object_geom_ids(model, 0)
        attrs = {
            "intrinsics": K.as_dict(),
            "obj_pose": [float(v) for v in pose],
            "table_z": float(lay.table_z),
            "extent": [float(v) for v in obj.extent],
            "mesh": obj.mesh_rel,
            "scale": obj.scale,
        }
        vr = ViewRenderer(model, params.camera)
        try:
            vr.render(poses[0])  # GL warm-up outside the timing
            t0 = time.perf_counter()
            first = None
            for k in range(n):
                obs = vr.render(poses[k])
                centre = (pose[:3] - poses[k, :3]) @ vr_rotation(poses[k])
                o, s, m = split_observation(
                    obs, K, geoms, centre, params.render, params.camera.far_m
                )
                view = StoredView(obj.object_id, k, o, s, poses[k], attrs, Path(tmp))
                quality(view, np.random.default_rng(k), params.scoring)
                if first is None and m.any():
                    first = (m, obs.depth, K)
            seconds = time.perf_counter() - t0
        finally:
            vr.close()
    m, depth, K = first
    return seconds, {"views": n, "quality": params.scoring.quality}, [m, depth, K]


def vr_rotation(pose7: np.ndarray) -> np.ndarray:
    from pipeline.geometry import quat_to_matrix

    return quat_to_matrix(pose7[3:])


def synthetic_observation(params: Params) -> tuple[np.ndarray, np.ndarray, tuple]:
    """A camera-resolution depth + mask of a plate 45 cm away (when no renderer is available)."""
    return bench.plate_observation(params)


def decision_ms(net, params: Params, mask, depth, intrinsics, pinned: bool = True) -> float:
    """Median ms of preprocess + forward of ``net`` (the network, or its traced decision,
    called the same way); ``pinned``: the pipeline's path
    (:func:`pipeline.inference.forward_one`, one torch thread), else torch's default threads."""
    from pipeline.inference import forward_one

    s = params.samples
    times = []
    with torch.no_grad():
        for _ in range(DECISIONS + 2):
            t0 = time.perf_counter()
            m, p = preprocess(
                mask, depth=depth, intrinsics=intrinsics, n_points=s.n_points, mask_size=s.mask_size
            )
            args = (
                torch.from_numpy(m.astype(np.float32))[None, None],
                torch.from_numpy(p)[None],
                CAM_Q if params.model.needs_pose else None,
            )
            forward_one(net, *args) if pinned else net(*args)
            times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times[2:])


#: for the pose input frames: a camera 0.3 m above and 0.5 m before the object, looking at it
CAM_Q = torch.from_numpy(matrix_to_quat(look_at(np.array([-0.5, 0.0, 0.3]), np.zeros(3)))).float()[
    None
]


def train_setup(params: Params):
    """The network in training mode, its optimiser and one synthetic batch of the default shapes."""
    torch.manual_seed(0)
    net = build_model(params.model).train()
    opt = make_optimizer(net, params.train)
    B, s = params.train.batch_size, params.samples
    g = torch.Generator().manual_seed(0)
    mask = (torch.rand(B, 1, s.mask_size, s.mask_size, generator=g) > 0.8).float()
    points = torch.randn(B, s.n_points, 3, generator=g) * 0.03 + torch.tensor([0.0, 0.0, 0.45])
    cam_q = CAM_Q.expand(B, 4) if net.cfg.needs_pose else None
    dt_true = torch.randn(B, 3, generator=g) * 0.1
    dq_true = torch.nn.functional.normalize(torch.randn(B, 4, generator=g), dim=-1)

    def step() -> None:
        dt, dq = net(mask, points, cam_q)
        loss, _ = mvp_loss(dt, dq, dt_true, dq_true, params.train.lambda_rot)
        opt.zero_grad()
        loss.backward()
        opt.step()

    return step, B


#: the training step's paths timed against each other: the default, plain BatchNorm, torch's max
TRAIN_PATHS = {
    "default": contextlib.nullcontext,
    "plain": plain_batchnorm,
    "torch_max": torch_argmax,
    "torch_grouped_sum": torch_grouped_sum,
}


def train_throughput(params: Params) -> dict[str, float]:
    """The training step on each of ``TRAIN_PATHS``, and the bare matmul, timed in paired rounds.

    Each of ``TRAIN_ROUNDS`` rounds runs every path (in ``TRAIN_PATHS`` order on even rounds,
    reversed on odd ones, so no path always follows another) as one untimed step, which absorbs
    the switch from the other path's tensors, then ``TRAIN_BLOCK`` timed ones, and times one
    ``MATMUL_ROUND_REPS`` matmul loop.  A busy host's drift moves a whole round together, so
    every ratio is the median of its per-round ratios: ``*_over_*`` for the paths, and
    ``steps_per_matmul_flop`` (the default's steps per second ÷ the matmul's FLOP/s; times the
    step's counted FLOPs, ``train_flops_over_matmul``).  Step times and samples/s are medians
    over the rounds."""
    step, B = train_setup(params)
    names = list(TRAIN_PATHS)
    times: dict[str, list[float]] = {k: [] for k in names}
    matmul: list[float] = []
    for r in range(TRAIN_ROUNDS):
        for name in names if r % 2 == 0 else names[::-1]:
            with TRAIN_PATHS[name]():
                step()  # untimed: the first step after another path's
                t0 = time.perf_counter()
                for _ in range(TRAIN_BLOCK):
                    step()
                times[name].append((time.perf_counter() - t0) / TRAIN_BLOCK)
        matmul.append(matmul_flops_per_s(reps=MATMUL_ROUND_REPS, blocks=1))
    median = statistics.median

    def over(ref: str) -> float:  # the default's speed over ref's, per round
        return median(a / b for a, b in zip(times[ref], times["default"], strict=True))

    step_s = median(times["default"])
    return {
        "step_s": step_s,
        "samples_per_s": B / step_s,
        "plain_samples_per_s": B / median(times["plain"]),
        "torch_max_samples_per_s": B / median(times["torch_max"]),
        "torch_grouped_sum_samples_per_s": B / median(times["torch_grouped_sum"]),
        "fused_over_plain": over("plain"),
        "max_compiled_over_torch": over("torch_max"),
        "grouped_sum_compiled_over_torch": over("torch_grouped_sum"),
        "matmul_flop_per_s": median(matmul),
        # per round: (1 / step_s) / matmul FLOP/s; times the step's FLOPs = flops_over_matmul
        "steps_per_matmul_flop": median(
            1 / (t * m) for t, m in zip(times["default"], matmul, strict=True)
        ),
    }


def batch_throughput(params: Params, alt: int = BATCH_ALT) -> dict[str, float]:
    """The default step at ``train.batch_size`` and at ``alt``, in ``BATCH_ROUNDS`` paired rounds
    (order alternating; an untimed step, then about 64 samples' worth of timed steps each).
    Returns samples/s at ``alt`` and the median per-round ratio of samples/s, alt over default."""
    steps = {}
    for b in (params.train.batch_size, alt):
        cfg = params.model_copy(update={"train": params.train.model_copy(update={"batch_size": b})})
        steps[b] = train_setup(cfg)[0]
    rates: dict[int, list[float]] = {b: [] for b in steps}
    order = list(steps)
    for r in range(BATCH_ROUNDS):
        for b in order if r % 2 == 0 else order[::-1]:
            steps[b]()  # untimed
            n = max(1, round(64 / b))
            t0 = time.perf_counter()
            for _ in range(n):
                steps[b]()
            rates[b].append(n * b / (time.perf_counter() - t0))
    base = params.train.batch_size
    return {
        "alt_samples_per_s": statistics.median(rates[alt]),
        "alt_over_default": statistics.median(
            a / d for a, d in zip(rates[alt], rates[base], strict=True)
        ),
    }


def train_flops(params: Params, plain: bool) -> int:
    """FLOPs of one training step (forward + backward; AdamW's elementwise work is not counted);
    ``plain``: with plain BatchNorm (the model's FLOPs)."""
    from torch.utils.flop_counter import FlopCounterMode

    step, _ = train_setup(params)
    with plain_batchnorm() if plain else contextlib.nullcontext():
        step()
        counter = FlopCounterMode(display=False)
        with counter:
            step()
    return int(counter.get_total_flops())


def matmul_flops_per_s(reps: int = MATMUL_REPS, blocks: int = 3) -> float:
    """FLOP/s of a bare float32 ``torch.matmul`` loop of ``reps`` products (median of
    ``blocks`` timed blocks)."""
    g = torch.Generator().manual_seed(0)
    a = torch.randn(MATMUL_N, MATMUL_N, generator=g)
    b = torch.randn(MATMUL_N, MATMUL_N, generator=g)
    out = torch.empty(MATMUL_N, MATMUL_N)
    torch.matmul(a, b, out=out)
    rates = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(reps):
            torch.matmul(a, b, out=out)
        rates.append(2 * MATMUL_N**3 * reps / (time.perf_counter() - t0))
    return statistics.median(rates)


def train_top_ops(params: Params, k: int = 6) -> list[dict]:
    """The ops with the most self CPU time in two training steps (``torch.profiler``)."""
    from torch.profiler import ProfilerActivity, profile

    step, _ = train_setup(params)
    step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(2):
            step()
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events) or 1
    return [
        {"op": e.key, "share": round(e.self_cpu_time_total / total, 3), "calls": e.count // 2}
        for e in events[:k]
    ]


def main() -> None:
    params = Params()
    trained = build_model(params.model)
    net = trained.eval().for_inference()  # what load_model gives the pipeline
    result: dict = {
        "device": "cpu",
        "torch_threads": torch.get_num_threads(),
        "parameters": count_parameters(trained),  # the inference copy has its BatchNorms folded
    }
    try:
        oracle_s, info, (mask, depth, K) = oracle(params)
        intrinsics = (K.fx, K.fy, K.cx, K.cy)
        result |= {"oracle_s": oracle_s, "oracle": info}
    except Exception as err:  # no GL context or quality function: report, time the rest
        print(f"oracle not measured: {type(err).__name__}: {err}", file=sys.stderr)
        mask, depth, intrinsics = synthetic_observation(params)
        oracle_s = None
        result["oracle_error"] = f"{type(err).__name__}: {err}"
    s = params.samples
    traced = trace_for_decisions(net, params.model, s.n_points, s.mask_size)
    # eager and traced alternate, so a busy machine's drift stays out of their ratio
    eager_ms, traced_ms = [], []
    for _ in range(3):
        eager_ms.append(decision_ms(net, params, mask, depth, intrinsics))
        traced_ms.append(decision_ms(traced or net, params, mask, depth, intrinsics))
    result["decision_ms"] = statistics.median(traced_ms)
    result["decision_ms_eager"] = statistics.median(eager_ms)
    result["decision_eager_over_traced"] = result["decision_ms_eager"] / result["decision_ms"]
    result["decision_traced"] = traced is not None
    result["decision_ms_default_threads"] = decision_ms(
        net, params, mask, depth, intrinsics, pinned=False
    )
    if oracle_s is not None:
        result["oracle_over_oneshot"] = 1000 * oracle_s / result["decision_ms"]
    tp = train_throughput(params)
    step_s = tp["step_s"]
    flops = train_flops(params, plain=True)
    result["train_samples_per_s"] = tp["samples_per_s"]
    result["train_samples_per_s_plain_bn"] = tp["plain_samples_per_s"]
    result["train_fused_over_plain"] = tp["fused_over_plain"]
    result["train_samples_per_s_torch_max"] = tp["torch_max_samples_per_s"]
    result["train_max_compiled_over_torch"] = tp["max_compiled_over_torch"]
    result["train_samples_per_s_torch_grouped_sum"] = tp["torch_grouped_sum_samples_per_s"]
    result["train_grouped_sum_compiled_over_torch"] = tp["grouped_sum_compiled_over_torch"]
    result["train_step_gflop"] = flops / 1e9
    result["train_step_gflop_executed"] = train_flops(params, plain=False) / 1e9
    result["train_gflop_per_s"] = flops / step_s / 1e9
    result["matmul_gflop_per_s"] = tp["matmul_flop_per_s"] / 1e9
    bt = batch_throughput(params)
    result["train_batch_alt"] = BATCH_ALT
    result["train_samples_per_s_batch_alt"] = bt["alt_samples_per_s"]
    result["train_batch_over_default"] = bt["alt_over_default"]
    result["train_top_ops"] = train_top_ops(params)
    result["train_flops_over_matmul"] = flops * tp["steps_per_matmul_flop"]
    bench.emit(result)


if __name__ == "__main__":
    bench.parser(__doc__, sets=False).parse_args()  # --help; no options
    main()
