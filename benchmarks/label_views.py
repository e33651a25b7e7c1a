"""How good are the labels?  Physical SR-5 at the Eq. 1 label view, per optimum extraction.

Run from the repo root after ``dvc repro optimum``:
``python benchmarks/label_views.py [--trials 60] [--start 0] [--group similar]``.

For each evaluation trial (the ``evaluate`` stage's own draws: object, pose, initial camera) the
target is observed and grasped (antipodal detector, top 5 executed in MuJoCo) from

* ``initial``: the trial's initial camera;
* ``top{M}``: the label view, i.e. Eq. 1 applied to the optimum that ``pipeline.optimum`` extracts
  from ``data/views`` + ``data/scores`` with ``optimum.top_m = M`` (clamped into the admissible
  region, aimed at the object) -- what MVPNet is trained to reach;
* ``best1``: the same with the single best-scored view as the optimum;
* ``heuristic`` and ``oracle16`` (16 random views scored with the quality function, the best).

It prints SR-5 per view with the paired-bootstrap 95 % interval of the difference to
``initial``; the last line is a JSON object.  This is what showed that clustering the top 64 of
128 views (the paper's ~half) gave labels barely better than the initial view (README, Results).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from pipeline.config import ComputeConfig, load_params  # noqa: E402

TOP_M = (64, 32, 16, 8)
PARAMS = load_params("params.yaml")


def label_positions() -> dict[str, dict[str, list | None]]:
    """object id -> {variant: optimum position in the object frame, or None}."""
    import zarr

    from pipeline.optimum import find_optimum, positions_in_object

    views = zarr.open_group("data/views", mode="r")
    scores = zarr.open_group("data/scores", mode="r")
    out: dict[str, dict[str, list | None]] = {}
    for oid in views.attrs["objects"]:
        g = views[oid]
        agg = scores[oid]["aggregate"][:]
        pos = positions_in_object(g["cam_pose"][:], np.array(g.attrs["obj_pose"]))
        visible = g["obj_count"][:] > 0
        rec: dict[str, list | None] = {}
        for m in TOP_M:
            cfg = PARAMS.optimum.model_copy(
                update={"top_m": m, "min_samples": min(PARAMS.optimum.min_samples, max(2, m // 4))}
            )
            rec[f"top{m}"] = find_optimum(pos, agg, visible, cfg)["position"]
        rec["best1"] = pos[int(np.argmax(agg))].tolist() if agg.max() > 0 else None
        out[oid] = rec
    return out


def _trial(args: tuple) -> dict[str, list[bool]]:
    from pipeline import evaluation as E
    from pipeline.geometry import best_position
    from pipeline.quality import check_scores, get_quality
    from pipeline.render import item_rng
    from pipeline.views import camera_poses, sample_positions

    job, labels, group, i = args
    params = job.params
    detect = E.resolve_detectors(["antipodal"])["antipodal"]
    execute = E._default_executor()
    quality = get_quality(params.scoring.quality)
    _, placements, rng = E.draw_scene(job, group, i)
    obj, scale = placements[0].obj, placements[0].scale
    world = E.World(params, placements)
    out: dict[str, list[bool]] = {}
    try:
        lay = world.layout
        pose0 = world.pose(0)
        centre = pose0[:3]
        cam0 = E.initial_camera(centre, params, lay, rng)
        sub = functools.partial(item_rng, params.seed, "evaluate", group, i)

        def grasp(name: str, pose: np.ndarray) -> None:
            view = world.observe(pose)
            g = detect(view, sub("detect", "antipodal", name), params)
            out[name] = [ok for ok, _ in world.execute(view, g, params.evaluate.top_n, execute)]

        grasp("initial", cam0)
        for name, p in labels[obj.object_id].items():
            if p is not None:
                t_best = best_position(centre, pose0[3:], np.asarray(p))
                pos, _ = E.clamp_to_region(t_best, centre, params.views, lay, sub("label", name))
                grasp(name, E.aimed_pose(pos, centre))
        grasp("heuristic", E.aimed_pose(E.heuristic_position(centre, params.views, lay), centre))
        cands = camera_poses(sample_positions(16, centre, params.views, lay, sub("oracle")), centre)
        q = []
        for k, p in enumerate(cands):
            view = world.observe(p)
            if len(view.obj_points) == 0:
                q.append(0.0)
                continue
            qv = E._quality_view(view, world, job, obj, scale, pose0, 100 + k)
            s = quality(qv, sub("quality", 100 + k), params.scoring)
            q.append(float(np.mean(check_scores(s, qv, params.scoring))))
        grasp("oracle16", cands[int(np.argmax(q))])
    finally:
        world.close()
    return out


def main() -> None:
    from pipeline import evaluation as E
    from pipeline.parallel import map_items

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--start", type=int, default=0, help="first trial index")
    ap.add_argument("--group", default="similar", choices=["similar", "novel"])
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    optima = json.loads(Path("data/optima.json").read_text())
    optima = optima.get("objects", optima)
    job = E.prepare_job(PARAMS, "models/mvpnet.pt", optima, ".")
    labels = label_positions()
    tasks = [(job, labels, a.group, i) for i in range(a.start, a.start + a.trials)]
    compute = ComputeConfig(
        scheduler="local" if a.workers > 1 else "synchronous", workers=max(1, a.workers)
    )
    res = map_items(_trial, tasks, compute, desc="label views")
    rng = np.random.default_rng(0)
    result: dict = {
        "trials": a.trials,
        "group": a.group,
        "start": a.start,
        "sr5": {},
        "diff_ci": {},
    }
    for name in res[0]:
        rows = [r for r in res if name in r and "initial" in r]
        sr5 = np.array([sum(r[name]) / 5 for r in rows])
        d = sr5 - np.array([sum(r["initial"]) / 5 for r in rows])
        boot = d[rng.integers(0, len(d), (2000, len(d)))].mean(axis=1)
        lo, hi = np.percentile(boot, [2.5, 97.5])
        result["sr5"][name] = round(100 * float(sr5.mean()), 1)
        result["diff_ci"][name] = [round(100 * float(x), 1) for x in (d.mean(), lo, hi)]
        print(
            f"{name:10s} SR-5 {100 * sr5.mean():5.1f}  vs initial {100 * d.mean():+5.1f} "
            f"[{100 * lo:+.1f}, {100 * hi:+.1f}]  n={len(rows)}"
        )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
