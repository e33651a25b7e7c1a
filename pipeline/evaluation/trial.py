"""One trial of Procedure 1: draw, settle, observe, let every relook method choose, grasp.

A trial (keyed by ``item_rng(seed, "evaluate", group, trial)``) draws its scene
(:func:`pipeline.evaluation.world.draw_scene`) and the initial camera
(:func:`pipeline.dataset.samples.initial_camera`, the samples stage's drawer, around the settled
centre).  Every method of :data:`pipeline.evaluation.relook.RELOOKS` then picks one view from the
initial observation; methods that land on the very same pose share its render, detections and
grasps (they observe the same thing).  At each view and for each detector (the same views for
all): observe, detect, execute the top ``evaluate.top_n`` candidates with a reset to S0 before
each -> c1, c5.

All randomness comes from named sub-streams of the trial's key (:data:`STREAM`), so adding a
method or a view leaves every other draw unchanged.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from pipeline.evaluation import relook as R
from pipeline.evaluation.world import (
    DetectFn,
    Job,
    View,
    World,
    _loaded_model,
    default_executor,
    draw_scene,
    resolve_detectors,
)
from pipeline.geometry import quat_to_matrix
from pipeline.rng import Stream, item_rng

PLOT_TRIALS = 2  # trials per group whose initial/optimized views are plotted

# named sub-streams of a trial's key (item_rng(seed, "evaluate", group, trial, *name))
STREAM = {
    "quality": "quality",  # + method name | ("oracle", i) | ("extra", i): the quality draw
    "detect": "detect",  # + detector, method name: the detector's sampling
    "extra": "extra",  # the correlation's extra view positions
}


@dataclass
class ViewResult:
    """One view of a trial: where, at what cost, how good, and what physics said per detector.

    cam_pose: (7,) world; travel_m: distance from the initial camera (m); decision_s: time to
    choose it (s); quality: mean ``scoring.quality`` (NaN when not scored, ``mvp results``);
    shared_with: the earlier method whose identical pose this one reused (or None).
    """

    cam_pose: np.ndarray
    travel_m: float
    decision_s: float
    quality: float
    mask_pixels: int
    outcomes: dict[str, list[bool]] = field(default_factory=dict)
    reasons: dict[str, list[str]] = field(default_factory=dict)
    best: dict[str, tuple[np.ndarray, float]] = field(default_factory=dict)  # top grasp, camera
    shared_with: str | None = None


@dataclass
class TrialResult:
    """One trial.  ``views``: method -> result (a method absent here was not applicable);
    ``pred_obj`` / ``label_obj``: MVPNet's raw predicted position and the Eq. 1 label position,
    both (3,) in the object's frame at S0 (metres; for the figures only, never a decision)."""

    group: str
    trial: int
    object_id: str
    obj_pose: np.ndarray
    views: dict[str, ViewResult]
    extra: list[ViewResult]
    clamped: bool
    predicted: bool  # False when the initial view showed too little of the target to predict
    label_error_m: float | None  # |predicted position - Eq. 1 t_best| where the optimum is known
    timers: dict[str, float]
    plot: dict[str, Any] | None = None
    clamp_reason: str | None = None
    pred_obj: np.ndarray | None = None
    label_obj: np.ndarray | None = None
    routed: bool | None = None  # a routed checkpoint's wall network answered (docs/wall_policy.md)


def label_optimum(
    job: Job,
    object_id: str,
    pose: np.ndarray | None = None,
    rest: np.ndarray | None = None,
    label: str = "eq1",
) -> np.ndarray | None:
    """(3,) the object's optimum in its own frame (``data/optima.json``) for the label design
    ``label`` (``samples.label``'s: eq1, yaw, world; docs/yaw_labels.md) at the object's ``pose``
    turned from its canonical ``rest``, or None: no optimum, or ``yaw`` without yaw bins."""
    from pipeline.dataset.samples import label_optimum as choose

    opt = job.optima.get(object_id)
    if opt is None or opt.get("status") not in ("ok", "fallback"):
        return None
    if label == "yaw" and "yaw_bins" not in opt:
        return None
    return choose(opt, pose, rest, label)


def admissible_label(
    job: Job, object_id: str, pose: np.ndarray, layout, pick: str = "best"
) -> np.ndarray | None:
    """(3,) ``samples.label: eq1_admissible``'s (``pick`` best) or ``eq1_nearest``'s (``pick``
    nearest) optimum (object frame) at the object's true ``pose``: the best, or the nearest Eq.
    1's optimum, of its ranked canonical views admissible there; or None (no optimum, none
    admissible, or optima.json written before it kept ``ranked`` views)."""
    from pipeline.dataset.samples import admissible_optimum

    opt = job.optima.get(object_id)
    if opt is None or "ranked" not in opt:
        return None
    return admissible_optimum(opt, pose, job.params.views, layout, pick)


def run_trial(
    job: Job,
    group: str,
    trial: int,
    detectors: Mapping[str, DetectFn] | None = None,
    executor=None,
    quality_fn=None,
    methods: tuple[str, ...] | None = None,
) -> TrialResult:
    """Procedure 1 for one trial and every method and detector (see the module doc).

    ``detectors``, ``executor`` (``physics.execute_grasp``-like) and ``quality_fn`` default to
    the configured ones; tests inject scripted versions.  ``methods`` defaults to every
    registered relook (``initial`` always runs first: it is the reference).
    """
    from pipeline.dataset.samples import initial_camera
    from pipeline.geometry import best_position
    from pipeline.quality import get_quality
    from pipeline.views import camera_poses, sample_positions

    params = job.params
    ev = params.evaluate
    detectors = dict(detectors) if detectors is not None else resolve_detectors(ev.detectors)
    executor = executor or default_executor()
    quality_fn = quality_fn or get_quality(params.scoring.quality, params)
    methods = tuple(methods or job.methods or R.RESULTS_METHODS)
    t_trial = time.perf_counter()
    j, placements, rng = draw_scene(job, group, trial)
    obj, scale = placements[0].obj, placements[0].scale
    world = World(params, placements)
    try:
        lay = world.layout
        obj_pose0 = world.pose(0)  # at S0
        centre = obj_pose0[:3]
        cam0 = initial_camera(centre, params, lay, rng)
        sub = functools.partial(item_rng, params.seed, Stream.EVALUATE, group, trial)

        def score(view: View, i: int, *name: Any) -> float:
            return R.score_view(
                view,
                world,
                obj,
                scale,
                obj_pose0,
                quality_fn,
                sub(STREAM["quality"], *name),
                params,
                i,
            )

        views: dict[str, ViewResult] = {}
        seen: dict[str, View] = {}

        def evaluate_view(name: str, pose: np.ndarray, decision_s: float, view: View | None = None):
            travel = float(np.linalg.norm(pose[:3] - cam0[:3]))
            for other, res in views.items():  # the same pose seen already: same observation
                if np.array_equal(res.cam_pose, pose):
                    seen[name] = seen[other]
                    return replace(res, travel_m=travel, decision_s=decision_s, shared_with=other)
            view = view if view is not None else world.observe(pose)
            seen[name] = view
            q = float("nan") if job.results_mode else score(view, len(views), name)
            res = ViewResult(pose, travel, decision_s, q, int(view.mask.sum()))
            for det, fn in detectors.items():
                t = time.perf_counter()
                g = fn(view, sub(STREAM["detect"], det, name), params)
                world.timers["detect_s"] += time.perf_counter() - t
                done = world.execute(view, g, ev.top_n, executor)
                res.outcomes[det] = [ok for ok, _ in done]
                res.reasons[det] = [why for _, why in done]
                if len(g):
                    res.best[det] = (g.poses[0].copy(), float(g.widths[0]))
            return res

        v0 = world.observe(cam0)
        views["initial"] = evaluate_view("initial", cam0, 0.0, v0)
        # what the robot knows of the object's position: the estimate from the initial cloud; only
        # the label views (`label`, `label_yaw`, `label_world`) and the privileged ceiling are
        # given the true pose, and the oracle scores its views in the true scene (which also
        # sets up every trial and scores its outcome)
        seen_c = R.estimated_centre(v0, params)
        p_obj = label_optimum(job, obj.object_id)
        p_yaw = label_optimum(job, obj.object_id, obj_pose0, job.rest(j), "yaw")
        p_world = label_optimum(job, obj.object_id, obj_pose0, job.rest(j), "world")
        p_adm = admissible_label(job, obj.object_id, obj_pose0, lay)
        p_near = admissible_label(job, obj.object_id, obj_pose0, lay, "nearest")
        R0 = quat_to_matrix(obj_pose0[3:])
        ctx = R.RelookContext(
            params=params,
            layout=lay,
            view0=v0,
            centre=seen_c,
            stream=sub,
            world=world,
            score=lambda view, i: score(view, i, "oracle", i),
            net=lambda: _loaded_model(job.checkpoint, params),  # once per process
            label_pos=None if p_obj is None else best_position(centre, obj_pose0[3:], p_obj),
            label_yaw_pos=None if p_yaw is None else best_position(centre, obj_pose0[3:], p_yaw),
            label_world_pos=None
            if p_world is None
            else best_position(centre, obj_pose0[3:], p_world),
            label_admissible_pos=None
            if p_adm is None
            else best_position(centre, obj_pose0[3:], p_adm),
            label_nearest_pos=None
            if p_near is None
            else best_position(centre, obj_pose0[3:], p_near),
            world_offset=None if job.world_offset is None else np.asarray(job.world_offset),
            true_obj_pose=obj_pose0,
        )
        for name in methods:
            if name == "initial":
                continue
            if name in ("optimized", "optimized_aimed"):
                _ = ctx.prediction()  # computed once, timed inside (without the loading)
            elif name == "critic":
                _ = ctx.net()  # loaded once per process, outside the decision time
            t = time.perf_counter()
            d = R.RELOOKS[name](ctx)
            if d.pose is None:
                continue  # not applicable to this trial (reported as absent)
            views[name] = evaluate_view(name, d.pose, time.perf_counter() - t + d.extra_s)

        extra = []
        if job.extra_views and not job.results_mode:
            x_pos = sample_positions(
                job.extra_views, centre, params.views, lay, sub(STREAM["extra"])
            )
            for i, p in enumerate(camera_poses(x_pos, centre)):
                view = world.observe(p)
                res = ViewResult(
                    p,
                    float(np.linalg.norm(p[:3] - cam0[:3])),
                    0.0,
                    score(view, 100 + i, "extra", i),
                    int(view.mask.sum()),
                )
                for det, fn in detectors.items():
                    g = fn(view, sub(STREAM["detect"], det, "extra", i), params)
                    done = world.execute(view, g, ev.top_n, executor)
                    res.outcomes[det] = [ok for ok, _ in done]
                    res.reasons[det] = [why for _, why in done]
                extra.append(res)

        clamped, predicted, raw = False, False, None
        if "prediction" in ctx.cache:
            opt_pose, clamped, predicted, raw, _ = ctx.cache["prediction"]
        reason = None
        if "prediction" in ctx.cache:
            reason = (
                "no_prediction"
                if not predicted
                else R.clamp_reason(raw, seen_c, params.views, lay)
                if clamped
                else None
            )
        label_err = None
        if predicted and ctx.label_pos is not None:
            label_err = float(np.linalg.norm(opt_pose[:3] - ctx.label_pos))

        plot = None
        if trial < PLOT_TRIALS and "optimized" in views:
            first = next(iter(detectors))
            plot = {"detector": first}
            for name in ("initial", "optimized"):
                v = seen[name]
                plot[name] = {
                    "depth": v.depth,
                    "mask": v.mask,
                    "best": views[name].best.get(first),
                    "outcomes": views[name].outcomes[first],
                }
        timers = dict(world.timers)
    finally:
        world.close()
    timers["trial_s"] = time.perf_counter() - t_trial
    return TrialResult(
        group=group,
        trial=trial,
        object_id=obj.object_id,
        obj_pose=obj_pose0,
        views=views,
        extra=extra,
        clamped=clamped,
        predicted=predicted,
        label_error_m=label_err,
        timers=timers,
        plot=plot,
        clamp_reason=reason,
        pred_obj=None if raw is None else R0.T @ (raw - centre),
        label_obj=p_obj,
        routed=ctx.cache.get("route", {}).get("routed"),
    )
