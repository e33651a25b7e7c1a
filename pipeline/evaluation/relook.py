"""Where to look next: the relook methods as a registry (name -> function) and their helpers.

Every method gets a :class:`RelookContext` (the initial view, the object's centre as estimated
from it, streams, the world for rendering candidate views) and returns a :class:`Decision`: the
camera pose to observe from, or ``None`` when the method cannot be applied to this trial (e.g.
``label`` for an object without an Eq. 1 optimum).  Adding a baseline is one function decorated
with :func:`register_relook`.  No method is given the object's true pose, except ``label`` (and
``label_yaw``), which carries the object's optimum to its pose exactly as the training labels do
(its clamping and aiming still use the estimate), and ``optimized`` when the checkpoint is the
privileged ceiling (``model.privileged_pose``), a diagnostic no robot can run.

The oracle's scoring loop (:func:`score_view`, :func:`oracle_search`) lives here too: the
evaluation and ``benchmarks/label_views.py`` / ``benchmarks/quality_physics.py`` use it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.config import Params
from pipeline.errors import MvpError
from pipeline.evaluation.world import MIN_MASK_PIXELS, View
from pipeline.geometry import look_at, matrix_to_quat, quat_to_matrix

# clamp reasons, in the order they are checked (the first failing one is reported)
CLAMP_REASONS = ("non_finite", "azimuth", "elevation", "distance", "sight_line")


# ---- admissible-region helpers -----------------------------------------------------------------
def clamp_reason(pos: np.ndarray, centre: np.ndarray, views, layout) -> str | None:
    """Why ``pos`` (world) is not admissible around ``centre``: the first of
    :data:`CLAMP_REASONS` that fails, or None when it is admissible."""
    from pipeline.views import admissible, offset_to_spherical

    pos = np.asarray(pos, dtype=np.float64)
    if not np.all(np.isfinite(pos)):
        return "non_finite"
    if admissible(pos[None], centre, views, layout)[0]:
        return None
    az_r, el_r, d_r = offset_to_spherical(pos - centre)
    az, el, d = float(np.degrees(az_r[0])), float(np.degrees(el_r[0])), float(d_r[0])
    tol = 1e-4
    if not views.azimuth_deg[0] - tol <= az <= views.azimuth_deg[1] + tol:
        return "azimuth"
    if not views.elevation_deg[0] - tol <= el <= views.elevation_deg[1] + tol:
        return "elevation"
    if not views.distance_m[0] - 1e-6 <= d <= views.distance_m[1] + 1e-6:
        return "distance"
    return "sight_line"


def clamp_to_region(
    pos: np.ndarray, centre: np.ndarray, views, layout, rng: np.random.Generator
) -> tuple[np.ndarray, bool]:
    """The nearest admissible camera position to ``pos`` (world) and whether it had to move.

    Spherical coordinates are clipped to the configured ranges, then azimuth and elevation are
    pulled toward the frontal, lowest view on an 11 x 11 grid until the sight line clears the
    walls; the admissible grid point nearest ``pos`` wins.  Falls back to the nearest of 256
    sampled admissible positions (never fails for a non-empty region).
    """
    from pipeline.views import (
        admissible,
        offset_to_spherical,
        sample_positions,
        spherical_to_offset,
    )

    pos = np.asarray(pos, dtype=np.float64)
    if np.all(np.isfinite(pos)) and admissible(pos[None], centre, views, layout)[0]:
        return pos, False
    if not np.all(np.isfinite(pos)):
        pos = (
            centre
            + spherical_to_offset(
                0.0, np.radians(np.mean(views.elevation_deg)), np.mean(views.distance_m)
            )[0]
        )
    az, el, dist = (float(v[0]) for v in offset_to_spherical(pos - centre))
    a0, a1 = np.radians(views.azimuth_deg)
    e0, e1 = np.radians(views.elevation_deg)
    az, el = float(np.clip(az, a0, a1)), float(np.clip(el, e0, e1))
    dist = float(np.clip(dist, *views.distance_m))
    a_home = float(np.clip(0.0, a0, a1))
    f = np.linspace(1.0, 0.0, 11)
    fa, fe = np.meshgrid(f, f, indexing="ij")
    grid_az = a_home + fa.ravel() * (az - a_home)
    grid_el = e0 + fe.ravel() * (el - e0)
    cand = centre + spherical_to_offset(grid_az, grid_el, np.full(grid_az.shape, dist))
    ok = admissible(cand, centre, views, layout)
    if not ok.any():
        cand = sample_positions(256, centre, views, layout, rng)
        ok = np.ones(len(cand), dtype=bool)
    cand = cand[ok]
    return cand[np.argmin(np.linalg.norm(cand - pos, axis=1))], True


def heuristic_position(centre: np.ndarray, views, layout) -> np.ndarray:
    """Frontal (azimuth 0 or the nearest admissible), mid distance, highest clear elevation."""
    from pipeline.views import admissible, spherical_to_offset

    a0, a1 = np.radians(views.azimuth_deg)
    e0, e1 = np.radians(views.elevation_deg)
    el = np.linspace(e1, e0, max(2, int(np.degrees(e1 - e0)) + 1))
    az = np.full(el.shape, float(np.clip(0.0, a0, a1)))
    cand = centre + spherical_to_offset(az, el, np.full(el.shape, float(np.mean(views.distance_m))))
    ok = np.flatnonzero(admissible(cand, centre, views, layout))
    if len(ok) == 0:
        raise MvpError(
            "heuristic view: no frontal view at mid distance clears the compartment; widen "
            "views.elevation_deg/distance_m or move the object nearer the opening"
        )
    return cand[ok[0]]


def aimed_pose(pos: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(7,) camera pose at ``pos`` looking at ``centre`` with no roll."""
    return np.concatenate([pos, matrix_to_quat(look_at(pos, centre))])


def estimated_centre(view: View, params: Params) -> np.ndarray:
    """The object's position (world) as the robot knows it from ``view``: the antipodal
    detector's centre-of-mass estimate (:func:`pipeline.grasps.antipodal.centre_of_mass_estimate`:
    the seen cloud's centroid moved back along the ray; 0.5 cm of error instead of the raw
    centroid's 1.4), or, with nothing seen, the point at the mean view distance on the axis."""
    from pipeline.grasps.antipodal import centre_of_mass_estimate

    R = quat_to_matrix(view.cam_pose[3:])
    if len(view.obj_points):
        return view.cam_pose[:3] + R @ centre_of_mass_estimate(view.obj_points)
    return view.cam_pose[:3] + R[:, 2] * float(np.mean(params.views.distance_m))


def predict_view(
    model,
    view: View,
    centre: np.ndarray,
    params: Params,
    layout,
    rng: np.random.Generator,
    obj_pose: np.ndarray | None = None,
) -> tuple[np.ndarray, bool, bool]:
    """MVPNet relook from ``view``: (target pose (7,), clamped, predicted)."""
    pose, clamped, predicted, _ = predict_relook(model, view, centre, params, layout, rng, obj_pose)
    return pose, clamped, predicted


def observed_inputs(
    model, view: View, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray] | None:
    """The network's preprocessed inputs from ``view`` (mask (M, M), points (P, 3)), or None when
    too little of the object is seen to decide from (then a network's relook stays)."""
    from pipeline.inference import preprocess

    if int(view.mask.sum()) < MIN_MASK_PIXELS or len(view.obj_points) < MIN_MASK_PIXELS:
        return None
    return preprocess(
        view.mask,
        points=view.obj_points,
        n_points=model.n_points,
        mask_size=model.mask_size,
        rng=rng,
    )


def predict_relook(
    model,
    view: View,
    centre: np.ndarray,
    params: Params,
    layout,
    rng: np.random.Generator,
    obj_pose: np.ndarray | None = None,
    info: dict[str, Any] | None = None,
) -> tuple[np.ndarray, bool, bool, np.ndarray | None]:
    """:func:`predict_view` plus the raw predicted position (3,) world, before any clamp (None
    when nothing was predicted).  ``obj_pose`` (7,): the object's true world pose, passed to the
    network only when it is the privileged ceiling (``model.privileged_pose``).

    A routed checkpoint (``model.wall``, ``mvp route``; docs/wall_policy.md) runs its primary
    network first (or its ``--test`` network, then the primary answers where that one's view
    passes); where that network's raw position is not admissible around ``centre`` for one of
    the checkpoint's reasons (``model.route_on``), its wall network answers from the same inputs, and that answer is clamped and aimed as any.
    ``info``, when given, gets ``routed``: whether the wall network answered (None: no routed
    checkpoint, or nothing predicted)."""
    from pipeline.geometry import object_in_camera
    from pipeline.inference import predict, target_pose

    seen = observed_inputs(model, view, rng)
    if seen is None:
        return view.cam_pose.copy(), False, False, None  # nothing to predict from: stay
    m, p = seen
    rel = None
    if model.cfg.privileged_pose and obj_pose is not None:
        rel = object_in_camera(view.cam_pose, obj_pose)
    routed = None
    if model.wall is None:
        dt, dq = predict(model, m, p, view.cam_pose[3:], rel)  # one torch thread (see predict)
    else:  # the test network (the primary unless --test) decides who answers
        first = "primary" if model.route_test is None else "test"
        dt, dq = predict(model, m, p, view.cam_pose[3:], rel, first)
        why = clamp_reason(target_pose(view.cam_pose, dt, dq)[:3], centre, params.views, layout)
        routed = why in model.route_on  # its view left the region: the wall network answers
        answer = "wall" if routed else "primary"
        if answer != first:
            dt, dq = predict(model, m, p, view.cam_pose[3:], rel, answer)
    target = target_pose(view.cam_pose, dt, dq)
    if info is not None:
        info["routed"] = routed
    raw = np.asarray(target[:3], dtype=np.float64).copy()
    pos, clamped = clamp_to_region(target[:3], centre, params.views, layout, rng)
    if clamped:
        # the predicted orientation belongs to another position: re-aim at the object as the
        # robot knows it (``centre``: the estimate from the view), not at its true centre
        target = aimed_pose(pos, centre)
    return target, clamped, True, raw


# ---- the oracle's scoring loop (one home) -------------------------------------------------------
def quality_view(view: View, world, obj, scale: float, obj_pose: np.ndarray, k: int):
    """The view as the quality functions see a rendered view (``pipeline.quality``)."""
    from pipeline.quality import scene_view

    return scene_view(
        obj,
        scale,
        obj_pose,
        world.K.as_dict(),
        world.layout.table_z,
        view.obj_points,
        view.scene_points,
        view.cam_pose,
        k,
    )


def score_view(
    view: View,
    world,
    obj,
    scale: float,
    obj_pose: np.ndarray,
    quality_fn,
    rng,
    params: Params,
    k: int = 0,
) -> float:
    """Mean quality (``scoring.quality``) of one rendered view; 0 when the target is unseen.
    Adds its time to ``world.timers['quality_s']``."""
    from pipeline.quality import mean_quality

    if len(view.obj_points) == 0:
        return 0.0
    t = time.perf_counter()
    q = mean_quality(
        quality_fn, quality_view(view, world, obj, scale, obj_pose, k), rng, params.scoring
    )
    world.timers["quality_s"] += time.perf_counter() - t
    world.timers["quality_views"] += 1
    return q


def oracle_search(
    world, candidates: np.ndarray, score: Callable[[View, int], float]
) -> tuple[np.ndarray, list[float]]:
    """Render every candidate pose (K, 7) from S0, score it with ``score(view, i)``; the best
    pose (7,) and all scores (the first best on ties)."""
    scores = [score(world.observe(p), i) for i, p in enumerate(candidates)]
    return candidates[int(np.argmax(scores))], scores


# ---- the registry ------------------------------------------------------------------------------
@dataclass
class RelookContext:
    """What a relook method may use (world frame, metres).

    view0:       the initial observation (camera cam0)
    centre:      (3,) the object's centre as estimated from view0 (:func:`estimated_centre`)
    stream:      name parts -> generator (the trial's named streams)
    world:       the trial's :class:`World` (to render candidate views from S0)
    score:       (view, index) -> quality, the oracle's scorer
    label_pos:   (3,) the Eq. 1 label position carried to the true object pose, or None (no
                 optimum for this object): only ``label`` reads it
    label_yaw_pos: (3,) the same from the optimum of the yaw bin nearest the object's yaw
                 (optima rendered at several ``render.yaws_deg``), or None: only ``label_yaw``
    label_world_pos: (3,) the canonical optimum's world offset from the true object centre, not
                 turned with the object's yaw (``samples.label: world``): only ``label_world``
    label_admissible_pos: (3,) ``samples.label: eq1_admissible``'s label at the true pose: the best
                 of the object's ranked canonical views whose Eq. 1 position is admissible
                 there, or None (none is): only ``label_admissible``
    label_nearest_pos: (3,) ``samples.label: eq1_nearest``'s: of those views, the one whose Eq. 1
                 position lies nearest the optimum's, or None: only ``label_nearest``
    world_offset:(3,) the training set's mean optimum offset from the object centre, or None
    net:         () -> the loaded MVPNet (lazy)
    true_obj_pose: (7,) the object's true world pose at S0, or None: only the privileged
                 ceiling (a ``model.privileged_pose`` network) is given it
    """

    params: Params
    layout: Any
    view0: View
    centre: np.ndarray
    stream: Callable[..., np.random.Generator]
    world: Any
    score: Callable[[View, int], float]
    net: Callable[[], Any]
    label_pos: np.ndarray | None = None
    label_yaw_pos: np.ndarray | None = None
    label_world_pos: np.ndarray | None = None
    label_admissible_pos: np.ndarray | None = None
    label_nearest_pos: np.ndarray | None = None
    world_offset: np.ndarray | None = None
    true_obj_pose: np.ndarray | None = None
    cache: dict[str, Any] = field(default_factory=dict)

    def prediction(self) -> tuple[np.ndarray, bool, bool, np.ndarray | None, float]:
        """MVPNet's (pose, clamped, predicted, raw position, seconds), computed once; a routed
        checkpoint's choice of network is ``cache["route"]["routed"]``."""
        if "prediction" not in self.cache:
            net = self.net()  # loaded once per process, outside the decision time
            t = time.perf_counter()
            out = predict_relook(
                net,
                self.view0,
                self.centre,
                self.params,
                self.layout,
                self.stream("optimized"),
                self.true_obj_pose,
                self.cache.setdefault("route", {}),
            )
            self.cache["prediction"] = (*out, time.perf_counter() - t)
        return self.cache["prediction"]


@dataclass(frozen=True)
class Decision:
    """A relook's choice: ``pose`` (7,) world camera pose, or None = not applicable here;
    ``extra_s`` decision time spent before this call (shared work, e.g. the prediction);
    ``clamped``: the method's position was moved into the admissible region."""

    pose: np.ndarray | None
    extra_s: float = 0.0
    clamped: bool = False


RelookFn = Callable[[RelookContext], Decision]
RELOOKS: dict[str, RelookFn] = {}
PROBES: set[str] = set()  # run only when named (`mvp results --methods`), never by default


def register_relook(name: str, probe: bool = False) -> Callable[[RelookFn], RelookFn]:
    """Register a relook method under ``name`` (the order of registration is the report's).
    A ``probe`` measures the world around a reference (docs/label_neighbourhood.md): `mvp
    results` runs it only when ``--methods`` names it."""

    def register(fn: RelookFn) -> RelookFn:
        if name in RELOOKS:
            raise MvpError(f"relook method {name!r} is registered twice")
        RELOOKS[name] = fn
        if probe:
            PROBES.add(name)
        return fn

    return register


@register_relook("initial")
def _initial(ctx: RelookContext) -> Decision:
    """Stay: the initial camera itself."""
    return Decision(ctx.view0.cam_pose.copy())


@register_relook("optimized")
def _optimized(ctx: RelookContext) -> Decision:
    """MVPNet on the initial observation -> ΔT -> target pose (Eq. 2 inverted), clamped into
    the admissible region and re-aimed at the estimated centre when clamped."""
    pose, clamped, _, _, dt = ctx.prediction()
    return Decision(pose, dt, clamped)


@register_relook("optimized_aimed")
def _optimized_aimed(ctx: RelookContext) -> Decision:
    """The same predicted (clamped) position, looking at the estimated centre with no roll."""
    pose, clamped, predicted, _, dt = ctx.prediction()
    return Decision(aimed_pose(pose[:3], ctx.centre) if predicted else pose, dt, clamped)


@register_relook("random")
def _random(ctx: RelookContext) -> Decision:
    """A random admissible view, looking at the estimated centre."""
    from pipeline.views import camera_poses, sample_positions

    pos = sample_positions(1, ctx.centre, ctx.params.views, ctx.layout, ctx.stream("random"))
    return Decision(camera_poses(pos, ctx.centre)[0])


@register_relook("heuristic")
def _heuristic(ctx: RelookContext) -> Decision:
    """Frontal, mid distance, the highest elevation whose sight line clears the compartment."""
    return Decision(
        aimed_pose(heuristic_position(ctx.centre, ctx.params.views, ctx.layout), ctx.centre)
    )


@register_relook("oracle")
def _oracle(ctx: RelookContext) -> Decision:
    """``evaluate.oracle_views`` random admissible views rendered and scored; the best one."""
    from pipeline.views import camera_poses, sample_positions

    ev = ctx.params.evaluate
    pos = sample_positions(
        ev.oracle_views, ctx.centre, ctx.params.views, ctx.layout, ctx.stream("oracle")
    )
    best, _ = oracle_search(ctx.world, camera_poses(pos, ctx.centre), ctx.score)
    return Decision(best)


def _clamped_aimed(ctx: RelookContext, pos: np.ndarray, name: str) -> Decision:
    p, moved = clamp_to_region(pos, ctx.centre, ctx.params.views, ctx.layout, ctx.stream(name))
    return Decision(aimed_pose(p, ctx.centre), clamped=moved)


@register_relook("label")
def _label(ctx: RelookContext) -> Decision:
    """The object's Eq. 1 label view carried to its pose (what MVPNet is trained to predict):
    the one reference that needs the true pose; clamped and aimed with the estimate.  Absent
    for an object without an optimum."""
    if ctx.label_pos is None:
        return Decision(None)
    return _clamped_aimed(ctx, ctx.label_pos, "label")


@register_relook("label_admissible")
def _label_admissible(ctx: RelookContext) -> Decision:
    """``label`` re-ranked where the world forbids it: the best of the object's ranked
    canonical views whose Eq. 1 position at the true pose is admissible (``samples.label:
    eq1_admissible``; docs/admissible_labels.md).  The same view as ``label`` whenever that is
    admissible; clamped and aimed with the estimate the same way.  Absent when no ranked view is
    admissible."""
    if ctx.label_admissible_pos is None:
        return Decision(None)
    return _clamped_aimed(ctx, ctx.label_admissible_pos, "label_admissible")


@register_relook("label_nearest")
def _label_nearest(ctx: RelookContext) -> Decision:
    """``label`` moved as little as the scored views allow where the world forbids it: of the
    object's ranked canonical views whose Eq. 1 position at the true pose is admissible, the one
    nearest Eq. 1's optimum (``samples.label: eq1_nearest``; docs/admissible_labels.md).  The
    same view as ``label`` whenever that is admissible; clamped and aimed with the estimate the
    same way.  Absent when no ranked view is admissible."""
    if ctx.label_nearest_pos is None:
        return Decision(None)
    return _clamped_aimed(ctx, ctx.label_nearest_pos, "label_nearest")


@register_relook("world_mean")
def _world_mean(ctx: RelookContext) -> Decision:
    """The training set's mean world-frame optimum offset from the (estimated) centre, clamped
    and aimed: what a network that learned only "the typical optimum" would do."""
    if ctx.world_offset is None:
        return Decision(None)
    return _clamped_aimed(ctx, ctx.centre + ctx.world_offset, "world_mean")


@register_relook("label_yaw")
def _label_yaw(ctx: RelookContext) -> Decision:
    """``label`` from the optimum rendered nearest the object's yaw (``samples.label: yaw``'s
    labels; docs/yaw_labels.md), clamped and aimed the same way.  Absent without yaw bins."""
    if ctx.label_yaw_pos is None:
        return Decision(None)
    return _clamped_aimed(ctx, ctx.label_yaw_pos, "label_yaw")


@register_relook("label_world")
def _label_world(ctx: RelookContext) -> Decision:
    """``label`` with the canonical optimum's offset from the object kept fixed in the world
    (``samples.label: world``; docs/yaw_labels.md): it does not turn with the object's yaw, as the
    compartment's walls do not.  Clamped and aimed the same way."""
    if ctx.label_world_pos is None:
        return Decision(None)
    return _clamped_aimed(ctx, ctx.label_world_pos, "label_world")


@register_relook("critic")
def _critic(ctx: RelookContext) -> Decision:
    """A ``model.critic`` checkpoint's choice (docs/critic.md): ``evaluate.critic_views``
    admissible views drawn around the estimated centre as the oracle's are, scored by the
    network from the initial observation alone (nothing rendered), the best one aimed at the
    estimated centre.  Absent for a checkpoint without a critic head; with nothing seen, stay."""
    from pipeline.inference import critic_scores
    from pipeline.views import sample_positions

    net = ctx.net()  # loaded once per process, outside the decision time
    if net.net.critic_head is None:
        return Decision(None)
    view = ctx.view0
    rng = ctx.stream("critic")
    pos = sample_positions(
        ctx.params.evaluate.critic_views, ctx.centre, ctx.params.views, ctx.layout, rng
    )
    seen = observed_inputs(net, view, rng)
    if seen is None:
        return Decision(view.cam_pose.copy())
    m, p = seen
    R = quat_to_matrix(view.cam_pose[3:])
    s = critic_scores(net, m, p, view.cam_pose[3:], (pos - view.cam_pose[:3]) @ R)
    return Decision(aimed_pose(pos[int(np.argmax(s))], ctx.centre))


# ---- probes: the world around the label (docs/label_neighbourhood.md) ---------------------------
LABEL_JITTER_M = {"label_jitter10": 0.10, "label_jitter20": 0.20}


def _label_jitter(name: str, radius_m: float) -> RelookFn:
    def relook(ctx: RelookContext) -> Decision:
        if ctx.label_pos is None:
            return Decision(None)
        d = ctx.stream(name, "direction").normal(size=3)
        return _clamped_aimed(ctx, ctx.label_pos + radius_m * d / np.linalg.norm(d), name)

    relook.__doc__ = (
        f"``label`` moved {100 * radius_m:.0f} cm in a uniformly random 3-D direction (the trial's "
        "own stream), then clamped and aimed the same way: what a network that misses its label "
        "by that much, in no preferred direction, would see.  Absent where ``label`` is."
    )
    return relook


for _name, _radius in LABEL_JITTER_M.items():
    register_relook(_name, probe=True)(_label_jitter(_name, _radius))


@register_relook("label_mean_half", probe=True)
def _label_mean_half(ctx: RelookContext) -> Decision:
    """Halfway from ``label`` to ``world_mean``'s position (the training set's mean optimum
    offset from the estimated centre), clamped and aimed the same way: what a network that
    regresses half-way to the mean label would see.  Absent where either is."""
    if ctx.label_pos is None or ctx.world_offset is None:
        return Decision(None)
    target = 0.5 * (ctx.label_pos + ctx.centre + ctx.world_offset)
    return _clamped_aimed(ctx, target, "label_mean_half")


METHODS = tuple(RELOOKS)
# what `mvp results` runs when --methods is not given: every relook but the probes
RESULTS_METHODS = tuple(m for m in METHODS if m not in PROBES)
