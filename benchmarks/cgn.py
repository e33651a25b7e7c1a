"""Contact-GraspNet's detection against the package's own path, in one process, interleaved.

``cgn_package_over_ours``: seconds per view of :func:`pipeline.grasps.contact_graspnet.detect_depth`
with the package's own pieces (torch-cluster's ``fps`` for the contact points, cgn-pytorch's
per-grasp ``build_6d_grasps`` loop, glibc's mmap of every large buffer) ÷ with ours (the numba
sampler, the vectorised poses, large buffers kept in the heap).  Every round asserts that both
give the same grasps, bit for bit.  Also reported: seconds per view for each and the minor page
faults per view (``getrusage``).

The views: a 5 x 8 x 6 cm box in the cabinet scene of ``params.yaml``, rendered from
``VIEWS`` admissible camera positions at the default resolution, as the evaluation's
Contact-GraspNet pass sees it.  One torch thread, as the detector runs.  Needs the optional
``cgn`` extra (``make setup-cgn``).  Prints one JSON line::

    python benchmarks/cgn.py
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import ctypes
import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline import bench
from pipeline.grasps import contact_graspnet as C

HALF = np.array([0.025, 0.04, 0.03])  # the box, half extents in metres
VIEWS = 4
ROUNDS = 3
GLIBC_DEFAULT_THRESHOLD = 128 * 1024  # malloc.h: M_MMAP_THRESHOLD and M_TRIM_THRESHOLD


def rendered_views(params) -> list[tuple]:
    """(depth with misses at 0, mask, intrinsics, camera pose) of the box from VIEWS cameras."""
    from pipeline.render import ViewRenderer, canonical_pose
    from pipeline.sim.camera import Intrinsics
    from pipeline.sim.catalog import make_object
    from pipeline.sim.layout import Layout
    from pipeline.sim.scene import Placement, build_spec, object_geom_ids
    from pipeline.views import camera_poses, sample_positions

    with tempfile.TemporaryDirectory() as tmp:
        path = bench.write_box(Path(tmp), HALF)
        obj = make_object(path, "box.obj", 1.0, "similar", params.objects)
        pose = canonical_pose(obj, params.scene, params.camera)
        lay = Layout.from_config(params.scene)
        positions = sample_positions(VIEWS, pose[:3], params.views, lay, np.random.default_rng(0))
        poses = camera_poses(positions, pose[:3])
        model = build_spec(
            params.scene, params.camera, [Placement(obj, pose[:3], pose[3:])]
        ).compile()
        K = Intrinsics.from_config(params.camera)
        geoms = object_geom_ids(model, 0)
        vr = ViewRenderer(model, params.camera)
        views = []
        try:
            for p in poses:
                f = vr.render(p)
                depth = np.where(f.depth < params.camera.far_m, f.depth, 0.0)
                views.append((depth, np.isin(f.geom, geoms), (K.fx, K.fy, K.cx, K.cy), p))
        finally:
            vr.close()
    return views


def package_path(model):
    """Switch ``detect_depth`` to the package's own pieces; returns the undo."""
    import torch
    from torch_geometric.nn import fps

    def torch_cluster_sample(points: np.ndarray) -> np.ndarray:
        pos = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
        batch = torch.zeros(len(pos), dtype=torch.int64)
        ratio = min(1.0, C.N_CONTACTS / len(pos))
        return fps(pos, batch, ratio=ratio, random_start=True).numpy()

    ours_sample, ours_build = C.contact_sample, model.build_6d_grasps
    C.contact_sample = torch_cluster_sample
    del model.build_6d_grasps  # the class's method: cgn-pytorch's loop
    libc = ctypes.CDLL(None)
    libc.mallopt(C.M_MMAP_THRESHOLD, GLIBC_DEFAULT_THRESHOLD)
    libc.mallopt(C.M_TRIM_THRESHOLD, GLIBC_DEFAULT_THRESHOLD)

    def undo() -> None:
        C.contact_sample = ours_sample
        model.build_6d_grasps = ours_build
        C.keep_large_buffers()

    return undo


def run(views) -> tuple[float, float, list]:
    """(seconds per view, minor faults per view, grasps) over the views, seeded per view."""
    out = []
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    t = time.perf_counter()
    for k, (depth, mask, K, pose) in enumerate(views):
        out.append(C.detect_depth(depth, mask, K, pose, np.random.default_rng(k)))
    seconds = (time.perf_counter() - t) / len(views)
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / len(views)
    return seconds, faults, out


def main() -> None:
    bench.parser(__doc__, sets=False).parse_args()  # --help; no options
    import torch

    C.require()
    if getattr(ctypes.CDLL(None), "mallopt", None) is None:
        raise SystemExit("benchmarks/cgn.py: needs glibc (mallopt) for the baseline's allocator")
    torch.set_num_threads(1)
    params = bench.load_bench_params()
    views = rendered_views(params)
    model = C.load_model()
    run(views[:1])  # compile the sampler, warm the allocator
    ours_s, base_s, ours_f, base_f = [], [], [], []
    grasps = 0
    for _ in range(ROUNDS):
        undo = package_path(model)
        try:
            s, f, ref = run(views)
        finally:
            undo()
        base_s.append(s)
        base_f.append(f)
        s, f, got = run(views)
        ours_s.append(s)
        ours_f.append(f)
        if not bench.same_grasps(ref, got):
            raise SystemExit("benchmarks/cgn.py: the two paths gave different grasps")
        grasps = sum(len(g) for g in got)
    ours, base = statistics.median(ours_s), statistics.median(base_s)
    bench.emit(
        {
            "views": len(views),
            "grasps": grasps,
            "points_per_view": round(float(np.mean([(v[0] > 0).sum() for v in views]))),
            "cgn_view_s": round(ours, 3),
            "cgn_view_s_package": round(base, 3),
            "minflt_per_view": round(statistics.median(ours_f)),
            "minflt_per_view_package": round(statistics.median(base_f)),
            "cgn_package_over_ours": round(base / ours, 2),
        }
    )


if __name__ == "__main__":
    main()
