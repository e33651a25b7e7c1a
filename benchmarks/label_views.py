"""How good are the labels?  Physical SR-5 at the Eq. 1 label view, per optimum extraction.

Run from the repo root after ``dvc repro optimum``:
``python benchmarks/label_views.py [--trials 60] [--start 0] [--group similar]``.

For each evaluation trial (the ``evaluate`` stage's own draws: object, pose, initial camera) the
target is observed and grasped (antipodal detector, top 5 executed in MuJoCo) from

* ``initial``: the trial's initial camera;
* ``top{M}``: the label view, i.e. Eq. 1 applied to the optimum that ``pipeline.optimum`` extracts
  from ``data/views`` + ``data/scores`` with ``optimum.top_m = M`` (clamped into the admissible
  region, aimed at the object as estimated from the initial view) -- what MVPNet is trained to
  reach: the evaluation's ``label`` relook (``pipeline.evaluation.relook``), same protocol;
* ``best1``: the same with the single best-scored view as the optimum;
* ``heuristic`` and ``oracle16`` (16 random views scored with the quality function, the best),
  the evaluation's own relooks (no true pose: region and aim from the estimated centre).

It prints SR-5 per view with the paired-bootstrap 95 % interval of the difference to
``initial``; the last line is a JSON object.  This is what showed that clustering the top 64 of
128 views (the paper's ~half) gave labels barely better than the initial view (README, Profiles).
"""

from __future__ import annotations

import argparse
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
    """One evaluation trial: initial, heuristic and the oracle (the evaluation's own relooks),
    then each label variant as the evaluation's ``label`` relook (Eq. 1 at the true pose,
    clamped and aimed with the centre estimated from the initial view)."""
    import dataclasses

    from pipeline import evaluation as E

    job, labels, group, i = args
    det = {"antipodal": E.DETECTORS["antipodal"]}
    base = E.run_trial(job, group, i, det, methods=("initial", "heuristic", "oracle"))
    out = {m: v.outcomes["antipodal"] for m, v in base.views.items()}
    out["oracle16"] = out.pop("oracle")
    for name, p in labels[base.object_id].items():
        if p is None:
            continue
        variant = dataclasses.replace(
            job, optima={base.object_id: {"status": "ok", "position": list(p)}}
        )
        r = E.run_trial(variant, group, i, det, methods=("initial", "label"))
        assert r.views["initial"].outcomes == base.views["initial"].outcomes  # same trial
        out[name] = r.views["label"].outcomes["antipodal"]
    return out


def main() -> None:
    from pipeline import evaluation as E
    from pipeline.metrics import counts_from_outcomes, paired_bootstrap, sr5
    from pipeline.parallel import map_items
    from pipeline.rng import item_rng

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--start", type=int, default=0, help="first trial index")
    ap.add_argument("--group", default="similar", choices=["similar", "novel"])
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    ev = PARAMS.evaluate.model_copy(update={"detectors": ("antipodal",), "oracle_views": 16})
    job = E.prepare_job(
        PARAMS.model_copy(update={"evaluate": ev}), "models/mvpnet.pt", {}, ".", results_mode=True
    )
    labels = label_positions()
    tasks = [(job, labels, a.group, i) for i in range(a.start, a.start + a.trials)]
    compute = ComputeConfig(
        scheduler="local" if a.workers > 1 else "synchronous", workers=max(1, a.workers)
    )
    res = map_items(_trial, tasks, compute, desc="label views")
    result: dict = {
        "trials": a.trials,
        "group": a.group,
        "start": a.start,
        "sr5": {},
        "diff_ci": {},
    }
    top_n = PARAMS.evaluate.top_n
    for name in res[0]:
        rows = [r for r in res if name in r and "initial" in r]
        base = counts_from_outcomes([r["initial"] for r in rows], top_n)
        c = counts_from_outcomes([r[name] for r in rows], top_n)
        d = paired_bootstrap(
            base, c, item_rng(PARAMS.seed, "label_views", "bootstrap", name), 2000
        )["sr5"]
        result["sr5"][name] = round(sr5(c), 1)
        result["diff_ci"][name] = [round(x, 1) for x in (d.diff, d.low, d.high)]
        print(
            f"{name:10s} SR-5 {sr5(c):5.1f}  vs initial {d.diff:+5.1f} "
            f"[{d.low:+.1f}, {d.high:+.1f}]  n={len(rows)}"
        )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
