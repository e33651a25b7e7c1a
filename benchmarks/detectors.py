"""The weight-free grasp detectors against their numpy references, in one process, interleaved.

``detect_reference_over_ours``: seconds per view of the antipodal and TSDF detectors together
with the numpy / per-grasp reference helpers (``collision.points_in_boxes_reference``, the
antipodal z-buffer's k-d tree ``antipodal.nn_distances_reference``; the TSDF detector's
``_swept_boxes_reference``, ``_inside_any_numpy`` and ``_candidate_frames_reference``) ÷ with
the compiled and vectorised ones the pipeline runs.
Every round asserts that both give the same grasps, bit for bit.  Also reported per detector.

The views are the evaluation's own: trial scenes of ``mvp results`` (``draw_scene``: a similar
object and its distractors in the cabinet) seen from the trial's initial camera and ``VIEWS - 1``
admissible camera positions, at the resolution of ``params.yaml``.  Prints one JSON line::

    python benchmarks/detectors.py [--trials 4]
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import statistics
import time

import numpy as np

from pipeline import bench
from pipeline.grasps import antipodal, collision
from pipeline.grasps import tsdf_detector as TD

VIEWS = 3  # per trial: the initial camera and two sampled positions
ROUNDS = 3


def trial_views(params, trials: int) -> list:
    """The evaluation's ``View`` of ``trials`` similar-object trial scenes from VIEWS cameras."""
    from pipeline.dataset.samples import initial_camera
    from pipeline.evaluation.run import eval_catalog
    from pipeline.evaluation.world import Job, World, draw_scene
    from pipeline.views import camera_poses, sample_positions

    cat = eval_catalog(params)
    groups = {"similar": tuple(i for i, o in enumerate(cat) if o.group == "similar")}
    job = Job(params, "", ".", {}, groups, objects=cat)
    views = []
    for t in range(trials):
        _, placements, rng = draw_scene(job, "similar", t)
        world = World(params, placements)
        try:
            centre = world.pose(0)[:3]
            cams = [initial_camera(centre, params, world.layout, rng)]
            pos = sample_positions(VIEWS - 1, centre, params.views, world.layout, rng)
            cams += list(camera_poses(pos, centre))
            views += [world.observe(c) for c in cams]
        finally:
            world.close()
    return views


def reference_helpers():
    """Switch the detectors to the reference helpers; returns the undo."""
    saved = (
        collision.points_in_boxes,
        antipodal.nn_distances,
        TD._swept_boxes,
        TD._inside_any,
        TD._candidate_frames,
    )
    collision.points_in_boxes = collision.points_in_boxes_reference
    antipodal.nn_distances = antipodal.nn_distances_reference
    TD._swept_boxes = TD._swept_boxes_reference
    TD._inside_any = TD._inside_any_numpy
    TD._candidate_frames = TD._candidate_frames_reference

    def undo() -> None:
        (
            collision.points_in_boxes,
            antipodal.nn_distances,
            TD._swept_boxes,
            TD._inside_any,
            TD._candidate_frames,
        ) = saved

    return undo


def run_all(views, params) -> tuple[dict[str, float], list]:
    """Seconds per view for each detector over ``views``, and every output."""
    from pipeline.evaluation.world import DETECTORS

    secs, outs = {}, []
    for name in ("antipodal", "tsdf"):
        fn = DETECTORS[name]
        t = time.perf_counter()
        for i, v in enumerate(views):
            outs.append(fn(v, np.random.default_rng(i), params))
        secs[name] = (time.perf_counter() - t) / len(views)
    return secs, outs


def main() -> None:
    ap = bench.parser(__doc__)
    ap.add_argument("--trials", type=int, default=4, help="trial scenes (VIEWS views each)")
    args = ap.parse_args()
    params = bench.load_bench_params(sets=args.set)
    views = trial_views(params, args.trials)
    run_all(views[:2], params)  # compile / warm both paths
    undo = reference_helpers()
    run_all(views[:2], params)
    undo()
    ours: dict[str, list[float]] = {"antipodal": [], "tsdf": []}
    ref: dict[str, list[float]] = {"antipodal": [], "tsdf": []}
    for _ in range(ROUNDS):
        s_ours, o_ours = run_all(views, params)
        undo = reference_helpers()
        try:
            s_ref, o_ref = run_all(views, params)
        finally:
            undo()
        if not bench.same_grasps(o_ours, o_ref):
            raise SystemExit("the compiled helpers changed a detector's grasps")
        for k in ours:
            ours[k].append(s_ours[k])
            ref[k].append(s_ref[k])
    med = {k: (statistics.median(ref[k]), statistics.median(ours[k])) for k in ours}
    total_ref = sum(r for r, _ in med.values())
    total_ours = sum(o for _, o in med.values())
    bench.emit(
        {
            "views": len(views),
            "rounds": ROUNDS,
            **{f"{k}_ms_reference": 1e3 * r for k, (r, _) in med.items()},
            **{f"{k}_ms_ours": 1e3 * o for k, (_, o) in med.items()},
            **{f"{k}_reference_over_ours": r / o for k, (r, o) in med.items()},
            "same_grasps": True,
            "detect_reference_over_ours": total_ref / total_ours,
        }
    )


if __name__ == "__main__":
    main()
