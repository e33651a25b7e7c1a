"""Render-stage throughput vs a bare mujoco.Renderer loop, and the 2-worker speed-up.

Run from the repo root: ``python benchmarks/render.py``.  The last line is a JSON object:
``views_per_s`` (stage, one process), ``stage_vs_bare`` (stage ÷ a bare depth+segmentation
``mujoco.Renderer`` loop over the same scene, resolution and camera poses, same process;
target >= 0.8) and ``speedup_2_workers`` (``render_all`` on a 2-worker LocalCluster ÷ 1 worker,
each leg >= 30 s; target >= 1.7); ``stage_vs_bare_1280x720`` the same ratio at the paper's
resolution.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline import bench
from pipeline.config import ComputeConfig
from pipeline.render import canonical_pose, render_all, render_object
from pipeline.sim.catalog import build_catalog
from pipeline.sim.layout import Layout
from pipeline.sim.scene import Placement, build_spec
from pipeline.views import camera_poses, sample_positions


def bare_loop(params, obj, n_views: int) -> float:
    """Views/s of a bare depth + segmentation render loop (no stage code)."""
    import mujoco  # after pipeline.bench set the headless GL backend

    pose = canonical_pose(obj, params.scene, params.camera)
    lay = Layout.from_config(params.scene)
    pos = sample_positions(n_views, pose[:3], params.views, lay, np.random.default_rng(0))
    poses = camera_poses(pos, pose[:3])
    model = build_spec(params.scene, params.camera, [Placement(obj, pose[:3], pose[3:])]).compile()
    data = mujoco.MjData(model)
    r = mujoco.Renderer(model, params.camera.height, params.camera.width)
    from pipeline.geometry import cv_to_mujoco_quat

    t = time.perf_counter()
    for p in poses:
        model.cam_pos[0] = p[:3]
        model.cam_quat[0] = cv_to_mujoco_quat(p[3:])
        mujoco.mj_kinematics(model, data)
        r.update_scene(data, camera=0)
        r.enable_depth_rendering()
        r.render()
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        r.render()
        r.disable_segmentation_rendering()
    dt = time.perf_counter() - t
    r.close()
    return n_views / dt


def main() -> None:
    args = bench.parser(__doc__).parse_args()
    params = bench.load_bench_params(sets=args.set)
    n_views = 256
    params = params.model_copy(
        update={"render": params.render.model_copy(update={"n_views": n_views})}
    )
    catalog = build_catalog(params.objects)
    obj = catalog[0]
    bare = np.median([bare_loop(params, obj, n_views) for _ in range(3)])
    stage = []
    for _ in range(3):
        t = time.perf_counter()
        render_object(obj, params)
        stage.append(n_views / (time.perf_counter() - t))
    stage_vps = float(np.median(stage))
    print(f"bare loop {bare:.1f} views/s, stage {stage_vps:.1f} views/s (one process)")
    # the same ratio at the paper's 1280x720 (64 views: a few seconds per leg)
    hi = params.model_copy(
        update={
            "camera": params.camera.model_copy(update={"width": 1280, "height": 720}),
            "render": params.render.model_copy(update={"n_views": 64}),
        }
    )
    bare_hi = np.median([bare_loop(hi, obj, 64) for _ in range(3)])
    stage_hi = []
    for _ in range(3):
        t = time.perf_counter()
        render_object(obj, hi)
        stage_hi.append(64 / (time.perf_counter() - t))
    stage_hi_vps = float(np.median(stage_hi))
    print(f"1280x720: bare loop {bare_hi:.1f} views/s, stage {stage_hi_vps:.1f} views/s")

    # 2 workers vs 1: each leg renders enough objects to last >= 30 s
    per_obj = n_views / stage_vps
    n_obj = min(len(catalog), max(4, int(np.ceil(32.0 / per_obj)) * 2))
    legs = {}
    for workers in (1, 2):
        sub = params.model_copy(
            update={"objects": params.objects.model_copy(update={"n_similar": n_obj, "n_novel": 0})}
        )
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            render_all(sub, Path(tmp) / "views", ComputeConfig(scheduler="local", workers=workers))
            legs[workers] = time.perf_counter() - t
        print(f"{workers} worker(s): {n_obj} objects x {n_views} views in {legs[workers]:.1f} s")
    result = {
        "views_per_s": round(stage_vps, 2),
        "bare_views_per_s": round(float(bare), 2),
        "stage_vs_bare": round(stage_vps / float(bare), 3),
        "speedup_2_workers": round(legs[1] / legs[2], 3),
        "leg_s": {str(k): round(v, 1) for k, v in legs.items()},
        "resolution": [params.camera.width, params.camera.height],
        "stage_vs_bare_1280x720": round(stage_hi_vps / float(bare_hi), 3),
        "views_per_s_1280x720": round(stage_hi_vps, 2),
    }
    bench.emit(result)


if __name__ == "__main__":
    main()
