"""Does the quality function predict physical grasp success?  A fast check for detector work.

Run from the repo root (no pipeline outputs needed):
``python benchmarks/quality_physics.py [--trials 60] [--views 4] [--group similar]``.

For each of the ``evaluate`` stage's trial draws (object, pose, distractors, settled S0) it
renders ``--views`` random admissible views, scores each with ``scoring.quality`` and runs the
``--detector`` (default antipodal), executing its top ``evaluate.top_n`` candidates in MuJoCo.
``-S scoring.quality=tsdf --detector tsdf`` asks the same of the TSDF detector's own score.  It prints the
Spearman correlation between a view's quality and its physical SR-5 (pooled, and within trials:
the mean of per-trial correlations, which removes "this object is easy" from the pooled figure),
SR-5 by quality quartile, and the failure reasons per quartile; both correlations come with 95 %
bootstrap intervals over trials.  The last line is a JSON object.
The ``evaluate`` stage reports the same pooled correlation over its own views (target rho >= 0.3).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from pipeline.config import ComputeConfig, load_params  # noqa: E402

BOOTSTRAP = 1000  # resamples of the trials for the correlations' intervals


def trial_views(args: tuple) -> list[dict]:
    """Quality, top-N outcomes and reasons of ``n_views`` random views of one trial draw.

    The protocol of the evaluation's oracle: the trial's initial camera is observed, the views
    are drawn around (and look at) the centre estimated from it, and each is scored by the
    evaluation's scoring loop (``pipeline.evaluation.relook.score_view``)."""
    from pipeline import evaluation as ev
    from pipeline.dataset.samples import initial_camera
    from pipeline.quality import get_quality
    from pipeline.rng import item_rng
    from pipeline.views import camera_poses, sample_positions

    job, group, trial, n_views, detector = args
    params = job.params
    _, placements, rng = ev.draw_scene(job, group, trial)
    obj, scale = placements[0].obj, placements[0].scale
    world = ev.World(params, placements)
    quality = get_quality(params.scoring.quality, params)
    detect = ev.DETECTORS[detector]
    execute = ev.default_executor()
    sub = functools.partial(item_rng, params.seed, "quality_physics", group, trial)
    out = []
    try:
        pose0 = world.pose(0)
        cam0 = initial_camera(pose0[:3], params, world.layout, rng)
        seen_c = ev.estimated_centre(world.observe(cam0), params)
        pos = sample_positions(n_views, seen_c, params.views, world.layout, sub("views"))
        for k, cam in enumerate(camera_poses(pos, seen_c)):
            view = world.observe(cam)
            q = ev.score_view(view, world, obj, scale, pose0, quality, sub("q", k), params, k)
            g = detect(view, sub("d", k), params)
            done = world.execute(view, g, params.evaluate.top_n, execute)
            out.append(
                {
                    "trial": trial,
                    "object": obj.object_id,
                    "quality": q,
                    "sr5": sum(ok for ok, _ in done) / params.evaluate.top_n,
                    "reasons": [why for _, why in done],
                    "scores": [float(s) for s in g.scores[: params.evaluate.top_n]],
                }
            )
    finally:
        world.close()
    return out


def with_overrides(params, sets: list[str]):
    """``section.key=value`` overrides (values parsed as YAML), validated like params.yaml."""
    import yaml

    from pipeline.config import parse_params

    raw = params.model_dump(mode="json")
    for item in sets:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        if section not in raw or not name:
            raise SystemExit(f"-S {item}: use section.key=value with a params.yaml section")
        raw[section][name] = yaml.safe_load(value)
    return parse_params(raw, "command line")


def main() -> None:
    from pipeline.metrics import spearman
    from pipeline.parallel import map_items

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--group", default="similar", choices=("similar", "novel"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--detector", default="antipodal", choices=("antipodal", "tsdf"))
    ap.add_argument(
        "-S",
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a params key for this run, e.g. -S scoring.com_sigma_m=0",
    )
    a = ap.parse_args()
    from pipeline import evaluation as ev

    params = with_overrides(load_params("params.yaml"), a.set)
    cat = ev.eval_catalog(params, ".")
    groups = {g: tuple(i for i, o in enumerate(cat) if o.group == g) for g in ev.GROUPS}
    job = ev.Job(params, "", ".", {}, groups, 0, cat)  # no checkpoint: no model involved
    compute = ComputeConfig(
        scheduler="local" if a.workers > 1 else "synchronous", workers=a.workers
    )
    t = time.perf_counter()
    rows = [
        r
        for rs in map_items(
            trial_views,
            [(job, a.group, i, a.views, a.detector) for i in range(a.trials)],
            compute,
            desc="trials",
        )
        for r in rs
    ]
    seconds = time.perf_counter() - t
    q = np.array([r["quality"] for r in rows])
    s = np.array([r["sr5"] for r in rows])
    rho, p = spearman(q, s)
    trials = sorted({r["trial"] for r in rows})
    by_trial = {
        tr: (
            np.array([r["quality"] for r in rows if r["trial"] == tr]),
            np.array([r["sr5"] for r in rows if r["trial"] == tr]),
        )
        for tr in trials
    }
    within = [
        spearman(qi, si)[0] for qi, si in by_trial.values() if np.ptp(qi) > 0 and np.ptp(si) > 0
    ]
    # 95 % bootstrap intervals over trials (the unit the views are drawn in), seeded
    boot = np.random.default_rng(0)
    pooled_b, within_b = [], []
    for _ in range(BOOTSTRAP):
        pick = boot.integers(0, len(trials), size=len(trials))
        qb = np.concatenate([by_trial[trials[i]][0] for i in pick])
        sb = np.concatenate([by_trial[trials[i]][1] for i in pick])
        if np.ptp(qb) > 0 and np.ptp(sb) > 0:
            pooled_b.append(spearman(qb, sb)[0])
        if within:
            within_b.append(float(np.mean(boot.choice(within, size=len(within)))))
    quart = np.quantile(q, [0.25, 0.5, 0.75])
    bins = np.searchsorted(quart, q, side="right")
    by_q = {}
    for b in range(4):
        sel = [r for r, bb in zip(rows, bins, strict=True) if bb == b]
        reasons = Counter(x for r in sel for x in r["reasons"])
        by_q[f"q{b + 1}"] = {
            "views": len(sel),
            "quality_mean": float(np.mean([r["quality"] for r in sel])) if sel else None,
            "sr5": 100 * float(np.mean([r["sr5"] for r in sel])) if sel else None,
            "reasons": dict(sorted(reasons.items())),
        }
        print(f"quartile {b + 1}: {by_q[f'q{b + 1}']}")
    res = {
        "views": len(rows),
        "quality": params.scoring.quality,
        "detector": a.detector,
        "rho": float(rho),
        "p": float(p),
        "rho_ci": [float(v) for v in np.percentile(pooled_b, [2.5, 97.5])],
        "rho_within_trials_mean": float(np.mean(within)) if within else None,
        "rho_within_trials_ci": [float(v) for v in np.percentile(within_b, [2.5, 97.5])]
        if within_b
        else None,
        "trials_with_spread": len(within),
        "sr5": 100 * float(s.mean()),
        "by_quartile": by_q,
        "seconds": seconds,
    }
    print(
        f"Spearman(quality, SR-5) = {rho:.3f} {np.round(res['rho_ci'], 3).tolist()} pooled over "
        f"{len(rows)} views (p {p:.2g}); within trials {res['rho_within_trials_mean']} "
        f"{res['rho_within_trials_ci']} (95 % bootstrap over trials)"
    )
    print(json.dumps(res))


if __name__ == "__main__":
    main()
