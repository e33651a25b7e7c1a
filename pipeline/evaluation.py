"""Simulation evaluation (paper §IV, Procedure 1) with baselines, stage ``evaluate``.

One trial (a dask task, keyed by ``item_rng(seed, "evaluate", group, trial)``) draws an object of
its group and its pose exactly as a training sample does (:func:`pipeline.dataset.samples.
object_pose`), builds the scene with the gripper, settles it and captures S0, and draws the initial
camera as the samples stage does (admissible position facing the object + minor orientation
offsets).  Every method then picks one view:

* ``initial``    the initial camera itself;
* ``optimized``  MVPNet on the initial observation -> ΔT -> target pose (Eq. 2 inverted); a
                 position outside the admissible region is moved to the nearest admissible one
                 (and counted as a clamp), the camera then re-aimed at the estimated centre
                 (below);
* ``optimized_aimed`` the same predicted (clamped) position, the camera looking at the estimated
                 centre with no roll instead of the predicted Δq: the labels' q_target
                 is such a look-at, so the position carries the decision and a rotation error
                 cannot push the target toward the image edge;
* ``random``     a random admissible view, looking at the estimated centre;
* ``heuristic``  frontal (azimuth 0), mid distance, the highest elevation whose sight line clears
                 the compartment (FINDINGS.md: a strong rule in this scene);
* ``oracle``     ``evaluate.oracle_views`` random admissible views, rendered and scored with the
                 configured quality function (``scoring.quality``); the best one (its decision
                 time includes the renders and scoring).

No method is given the object's true pose: the admissible region of every relook (MVPNet's clamp,
the random, heuristic and oracle draws) is built around, and every relook looks at, the object's
centre as estimated from the initial cloud (:func:`estimated_centre`, the antipodal detector's
centre-of-mass estimate); the true pose only sets up the scene, draws the initial camera and
scores outcomes.

At each view and for each detector in ``evaluate.detectors`` (the same views for all): observe
(depth + segmentation -> target mask -> object cloud, scene cloud near the object, table plane;
camera frame), detect, and execute the top ``evaluate.top_n`` candidates in physics with a full
reset to S0 before each (``GraspExecution`` of Procedure 1) -> c1, c5.  Each view is also scored
with the quality function, so the correlation of quality and physical SR-5 comes for free (extra
random views are added when the trials' views number fewer than ``evaluate.correlation_views``).

Decluttering (paper §V, Table VIII) runs ``evaluate.declutter_rounds`` piles of three objects:
each object in turn is grasped (top-1) from the initial view or after an MVPNet relook; a success
parks the object away, two consecutive failures give it up; GSR and DR per run.

Library only: :func:`evaluate` returns the metrics dict; :func:`write_outputs` writes the JSON,
the markdown report and the plots atomically.
"""

from __future__ import annotations

import functools
import hashlib
import math
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import ComputeConfig, Params
from pipeline.errors import MvpError
from pipeline.geometry import look_at, matrix_to_quat, quat_to_matrix
from pipeline.grasps.types import Grasps
from pipeline.render import item_rng

METHODS = ("initial", "optimized", "optimized_aimed", "random", "heuristic", "oracle")
GROUPS = ("similar", "novel")
SETTLE_STEPS = 300  # 0.6 s: the drawn pose settles on the table before S0 is captured
MIN_MASK_PIXELS = 10  # fewer target pixels: the model has nothing to look at
PLOT_TRIALS = 2  # trials per group whose initial/optimized views are plotted
DECLUTTER_OBJECTS = 3
DECLUTTER_SPACING_M = 0.10  # x spacing of the pile's objects in the compartment
DECLUTTER_MAX_FAILS = 2  # consecutive failures on one object before it counts as failed
OBJECT_PARK = (3.0, -3.0, 3.0)  # where a removed object goes (weightless, far from the scene)


# ---- views and detectors -----------------------------------------------------------------------
@dataclass(frozen=True)
class View:
    """One observation of the target, camera frame (OpenCV), metres.

    cam_pose:     (7,) camera pose in the world (position + w-x-y-z)
    depth:        (H, W) float32 metric z-depth
    mask:         (H, W) bool target pixels (segmentation)
    obj_points:   (N, 3) float32 target cloud
    scene_points: (M, 3) float32 non-target points within render.scene_radius_m, voxelised
    table:        (n (3,), d): the table top as n.p + d = 0, n up
    intrinsics:   (fx, fy, cx, cy) pixels
    """

    cam_pose: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    obj_points: np.ndarray
    scene_points: np.ndarray
    table: tuple[np.ndarray, float]
    intrinsics: tuple[float, float, float, float]


DetectFn = Callable[[View, np.random.Generator, Params], Grasps]


def _detect_antipodal(view: View, rng: np.random.Generator, params: Params) -> Grasps:
    from pipeline.grasps import antipodal

    return antipodal.detect(view.obj_points, view.scene_points, rng, params.scoring, view.table)


def _detect_tsdf(view: View, rng: np.random.Generator, params: Params) -> Grasps:
    from pipeline.grasps.tsdf_detector import detect_tsdf

    return detect_tsdf(view.depth, view.mask, view.intrinsics, view.scene_points, rng, view.table)


DETECTORS: dict[str, DetectFn] = {"antipodal": _detect_antipodal, "tsdf": _detect_tsdf}


def resolve_detectors(names_: Sequence[str]) -> dict[str, DetectFn]:
    """``evaluate.detectors`` -> {name: fn}; :class:`MvpError` for an unknown or empty list."""
    if not names_:
        raise MvpError(f"evaluate.detectors is empty; list at least one of {sorted(DETECTORS)}")
    bad = [n for n in names_ if n not in DETECTORS]
    if bad:
        raise MvpError(
            f"evaluate.detectors: unknown detector(s) {bad}; use names from {sorted(DETECTORS)}"
        )
    if len(set(names_)) != len(names_):
        raise MvpError(f"evaluate.detectors={list(names_)} lists a detector twice")
    return {n: DETECTORS[n] for n in names_}


def table_plane(cam_pose: np.ndarray, table_z: float) -> tuple[np.ndarray, float]:
    """The world plane z = table_z as (n, d), n.p + d = 0 in the camera frame, n up."""
    R = quat_to_matrix(cam_pose[3:])
    n = R.T @ np.array([0.0, 0.0, 1.0])
    p = R.T @ (np.array([0.0, 0.0, table_z]) - cam_pose[:3])
    return n, float(-n @ p)


def cam_matrix(cam_pose: np.ndarray) -> np.ndarray:
    """(4, 4) world <- camera transform of a (7,) OpenCV camera pose."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(cam_pose[3:])
    T[:3, 3] = cam_pose[:3]
    return T


# ---- admissible-region helpers -----------------------------------------------------------------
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


# ---- per-process caches (built lazily in each worker) -----------------------------------------
def _key(*parts: Any) -> str:
    return hashlib.sha256("/".join(str(p) for p in parts).encode()).hexdigest()


@functools.lru_cache(maxsize=2)
def _catalog(objects_json: str, repo_root: str) -> tuple:
    from pipeline.config import ObjectsConfig
    from pipeline.sim.catalog import build_catalog

    return tuple(build_catalog(ObjectsConfig.model_validate_json(objects_json), repo_root))


@functools.lru_cache(maxsize=256)
def _rest_pose(objects_json: str, repo_root: str, index: int, scene_json: str, camera_json: str):
    from pipeline.config import CameraConfig, SceneConfig
    from pipeline.render import canonical_pose

    obj = _CATALOGS[_key(objects_json, repo_root)][index]
    return canonical_pose(
        obj,
        SceneConfig.model_validate_json(scene_json),
        CameraConfig.model_validate_json(camera_json),
    )


_MODELS: dict[str, Any] = {}
_CATALOGS: dict[str, tuple] = {}


def _loaded_model(checkpoint: str, params: Params):
    from pipeline.inference import load_model

    p = Path(checkpoint)
    key = _key(p.resolve(), p.stat().st_mtime_ns, params.model.model_dump_json())
    if key not in _MODELS:
        _MODELS.clear()
        _MODELS[key] = load_model(p, params.model)
    return _MODELS[key]


@dataclass(frozen=True)
class Job:
    """What every trial task needs (picklable; heavy objects are rebuilt per process)."""

    params: Params
    checkpoint: str
    repo_root: str
    optima: Mapping[str, Any]
    groups: Mapping[str, tuple[int, ...]]  # group -> catalog indices
    extra_views: int = 0  # random views per trial added for the correlation
    objects: tuple = ()  # the catalog, shipped to workers (rebuilding it costs ~12 s each)

    def catalog(self) -> tuple:
        return self.objects or _catalog(self.params.objects.model_dump_json(), self.repo_root)

    def rest(self, index: int) -> np.ndarray:
        p = self.params
        _CATALOGS.setdefault(_key(p.objects.model_dump_json(), self.repo_root), self.catalog())
        return _rest_pose(
            p.objects.model_dump_json(),
            self.repo_root,
            index,
            p.scene.model_dump_json(),
            p.camera.model_dump_json(),
        )


# ---- the simulated world of one trial ---------------------------------------------------------
class World:
    """One compiled scene (objects + gripper), its physics data, S0 and one renderer."""

    def __init__(self, params: Params, placements: list) -> None:
        import mujoco

        from pipeline.grasps import physics
        from pipeline.render import ViewRenderer
        from pipeline.sim.camera import Intrinsics
        from pipeline.sim.layout import Layout
        from pipeline.sim.scene import build_spec, object_geom_ids

        self.params = params
        self.layout = Layout.from_config(params.scene)
        spec = build_spec(params.scene, params.camera, placements)
        physics.add_gripper(spec, params.evaluate.grip_force_n)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        physics.settle(self.model, self.data, SETTLE_STEPS)
        self.s0 = physics.capture(self.model, self.data)
        self.K = Intrinsics.from_config(params.camera)
        self.geoms = [object_geom_ids(self.model, i) for i in range(len(placements))]
        self.renderer = ViewRenderer(self.model, params.camera)
        self.timers: Counter = Counter()

    def close(self) -> None:
        self.renderer.close()

    def body_name(self, i: int) -> str:
        from pipeline.sim import names

        return names.object_body(i)

    def pose(self, i: int = 0) -> np.ndarray:
        """(7,) current pose of object ``i`` (its free joint: bbox centre + w-x-y-z)."""
        m = self.model
        qa = int(m.jnt_qposadr[m.body_jntadr[m.body(self.body_name(i)).id]])
        return self.data.qpos[qa : qa + 7].copy()

    def centre(self, i: int = 0) -> np.ndarray:
        return self.pose(i)[:3]

    def reset(self) -> None:
        from pipeline.grasps import physics

        physics.reset(self.model, self.data, self.s0)

    def observe(self, cam_pose: np.ndarray, target: int = 0, from_s0: bool = True) -> View:
        """Render S0 (or, ``from_s0=False``, the current state) from ``cam_pose``; split out the
        target's mask and cloud and the scene cloud near it."""
        from pipeline.render import split_observation

        if from_s0:
            self.reset()
        t = time.perf_counter()
        self.renderer.data.qpos[:] = self.data.qpos
        obs = self.renderer.render(cam_pose)
        R = quat_to_matrix(cam_pose[3:])
        centre_cam = R.T @ (self.centre(target) - cam_pose[:3])
        obj, scene, mask = split_observation(
            obs,
            self.K,
            self.geoms[target],
            centre_cam,
            self.params.render,
            self.params.camera.far_m,
        )
        self.timers["render_s"] += time.perf_counter() - t
        K = self.K
        return View(
            cam_pose=np.asarray(cam_pose, dtype=np.float64),
            depth=obs.depth,
            mask=mask,
            obj_points=obj,
            scene_points=scene,
            table=table_plane(cam_pose, self.layout.table_z),
            intrinsics=(K.fx, K.fy, K.cx, K.cy),
        )

    def execute(
        self, view: View, grasps: Grasps, top_n: int, executor, target: int = 0, reset: bool = True
    ) -> list[tuple[bool, str]]:
        """Execute up to ``top_n`` candidates from S0 (reset before each); (success, reason)."""
        t = time.perf_counter()
        T_cam = cam_matrix(view.cam_pose)
        out = []
        for k in range(min(top_n, len(grasps))):
            if reset:
                self.reset()
            r = executor(
                self.model,
                self.data,
                T_cam @ grasps.poses[k],
                float(grasps.widths[k]),
                self.params.evaluate,
                self.body_name(target),
            )
            out.append((bool(r.success), str(r.reason)))
        self.timers["physics_s"] += time.perf_counter() - t
        self.timers["grasps"] += len(out)
        return out


def _default_executor():
    from pipeline.grasps.physics import execute_grasp

    return execute_grasp


# ---- one trial ---------------------------------------------------------------------------------
@dataclass
class ViewResult:
    """One view of a trial: where, at what cost, how good, and what physics said per detector."""

    cam_pose: np.ndarray
    travel_m: float
    decision_s: float
    quality: float
    mask_pixels: int
    outcomes: dict[str, list[bool]] = field(default_factory=dict)
    reasons: dict[str, list[str]] = field(default_factory=dict)
    best: dict[str, tuple[np.ndarray, float]] = field(default_factory=dict)  # top grasp, camera


@dataclass
class TrialResult:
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


def draw_scene(job: Job, group: str, trial: int) -> tuple[int, list, np.random.Generator]:
    """The trial's object (catalog index), placements and its setup generator (samples' draw)."""
    from pipeline.dataset.samples import object_pose, scale_levels
    from pipeline.sim.scene import Placement

    params = job.params
    members = job.groups[group]
    rng = item_rng(params.seed, "evaluate", group, trial)
    j = members[int(rng.integers(len(members)))]
    levels = scale_levels(params)
    scale = float(levels[int(rng.integers(len(levels)))])
    cat = job.catalog()
    pose = object_pose(params, job.rest(j), scale, cat[j], rng)
    placements = [Placement(cat[j], pose[:3], pose[3:], scale)]
    others = [k for k in members if k != j]
    for d in range(min(params.samples.distractors, len(others))):  # as samples.draw_sample
        k = others[int(rng.integers(len(others)))]
        dpose = object_pose(params, job.rest(k), 1.0, cat[k], rng)
        dpose[0] += (-1.0 if d % 2 == 0 else 1.0) * (0.09 + 0.02 * (d // 2))
        dpose[1] += rng.uniform(0.0, 0.05)
        placements.append(Placement(cat[k], dpose[:3], dpose[3:], 1.0))
    return j, placements, rng


def initial_camera(
    centre: np.ndarray, params: Params, layout, rng: np.random.Generator
) -> np.ndarray:
    """Admissible position facing ``centre`` + random minor orientation offsets (as samples)."""
    from pipeline.views import camera_poses, perturb_orientation, sample_positions

    cam = camera_poses(sample_positions(1, centre, params.views, layout, rng), centre)[0]
    cam[3:] = perturb_orientation(cam[3:], params.samples.rot_offset_deg, rng)
    return cam


def predict_view(
    model, view: View, centre: np.ndarray, params: Params, layout, rng: np.random.Generator
) -> tuple[np.ndarray, bool, bool]:
    """MVPNet relook from ``view``: (target pose (7,), clamped, predicted)."""
    from pipeline.inference import predict, preprocess, target_pose

    if int(view.mask.sum()) < MIN_MASK_PIXELS or len(view.obj_points) < MIN_MASK_PIXELS:
        return view.cam_pose.copy(), False, False  # nothing to predict from: stay
    m, p = preprocess(
        view.mask,
        points=view.obj_points,
        n_points=model.n_points,
        mask_size=model.mask_size,
        rng=rng,
    )
    dt, dq = predict(model, m, p)  # one torch thread (see predict)
    target = target_pose(view.cam_pose, dt, dq)
    pos, clamped = clamp_to_region(target[:3], centre, params.views, layout, rng)
    if clamped:
        # the predicted orientation belongs to another position: re-aim at the object as the
        # robot knows it (``centre``: the estimate from the view), not at its true centre
        target = aimed_pose(pos, centre)
    return target, clamped, True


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


def _quality_view(
    view: View, world: World, job: Job, obj, scale: float, obj_pose: np.ndarray, k: int
):
    """The view as the quality functions see a rendered view (``pipeline.quality``)."""
    from pipeline.quality import ViewObservation
    from pipeline.sim.catalog import mesh_root

    K = world.K
    attrs = {
        "object_id": obj.object_id,
        "group": obj.group,
        "mesh": obj.mesh_rel,
        "scale": obj.scale * scale,
        "obj_pose": [float(v) for v in obj_pose],
        "intrinsics": K.as_dict(),
        "table_z": float(world.layout.table_z),
        "extent": [float(v) for v in obj.extent * scale],
        "mass_kg": obj.mass_kg,
    }
    return ViewObservation(
        object_id=obj.object_id,
        view=k,
        obj_points=view.obj_points,
        scene_points=view.scene_points,
        cam_pose=view.cam_pose,
        attrs=attrs,
        mesh_root=mesh_root(job.params.objects, job.repo_root),
    )


def run_trial(
    job: Job,
    group: str,
    trial: int,
    detectors: Mapping[str, DetectFn] | None = None,
    executor=None,
    quality_fn=None,
) -> TrialResult:
    """Procedure 1 for one trial and every method and detector (see the module doc).

    ``detectors``, ``executor`` (``physics.execute_grasp``-like) and ``quality_fn`` default to
    the configured ones; tests inject scripted versions.
    """
    from pipeline.geometry import best_position
    from pipeline.quality import check_scores, get_quality
    from pipeline.views import camera_poses, sample_positions

    params = job.params
    ev = params.evaluate
    detectors = dict(detectors) if detectors is not None else resolve_detectors(ev.detectors)
    executor = executor or _default_executor()
    quality_fn = quality_fn or get_quality(params.scoring.quality)
    t_trial = time.perf_counter()
    j, placements, rng = draw_scene(job, group, trial)
    obj, scale = placements[0].obj, placements[0].scale
    world = World(params, placements)
    try:
        lay = world.layout
        obj_pose0 = world.pose(0)  # at S0
        centre = obj_pose0[:3]
        cam0 = initial_camera(centre, params, lay, rng)
        sub = functools.partial(item_rng, params.seed, "evaluate", group, trial)

        def score(view: View, k: int) -> float:
            if len(view.obj_points) == 0:
                return 0.0
            t = time.perf_counter()
            qv = _quality_view(view, world, job, obj, scale, obj_pose0, k)
            s = check_scores(quality_fn(qv, sub("quality", k), params.scoring), qv, params.scoring)
            world.timers["quality_s"] += time.perf_counter() - t
            return float(np.mean(s))

        def evaluate_view(
            name: str, pose: np.ndarray, decision_s: float, k: int, view: View | None = None
        ) -> ViewResult:
            view = view if view is not None else world.observe(pose)
            seen[name] = view
            res = ViewResult(
                cam_pose=pose,
                travel_m=float(np.linalg.norm(pose[:3] - cam0[:3])),
                decision_s=decision_s,
                quality=score(view, k),
                mask_pixels=int(view.mask.sum()),
            )
            for det, fn in detectors.items():
                t = time.perf_counter()
                g = fn(view, sub("detect", det, name), params)
                world.timers["detect_s"] += time.perf_counter() - t
                done = world.execute(view, g, ev.top_n, executor)
                res.outcomes[det] = [ok for ok, _ in done]
                res.reasons[det] = [why for _, why in done]
                if len(g):
                    res.best[det] = (g.poses[0].copy(), float(g.widths[0]))
            return res

        views: dict[str, ViewResult] = {}
        seen: dict[str, View] = {}
        v0 = world.observe(cam0)
        views["initial"] = evaluate_view("initial", cam0, 0.0, 0, v0)

        net = _loaded_model(job.checkpoint, params)  # once per process, not decision time
        t = time.perf_counter()
        # what the robot knows of the object's position: the estimate from the initial cloud; no
        # method is given the true pose (it only sets up the scene and scores the outcome)
        seen_c = estimated_centre(v0, params)
        opt_pose, clamped, predicted = predict_view(net, v0, seen_c, params, lay, sub("optimized"))
        dt_opt = time.perf_counter() - t
        views["optimized"] = evaluate_view("optimized", opt_pose, dt_opt, 1)

        # the same predicted position, looking at the object as observed (labels are look-ats)
        t = time.perf_counter()
        aim_pose = aimed_pose(opt_pose[:3], seen_c) if predicted else opt_pose
        views["optimized_aimed"] = evaluate_view(
            "optimized_aimed", aim_pose, dt_opt + time.perf_counter() - t, 5
        )

        t = time.perf_counter()
        r_pos = sample_positions(1, seen_c, params.views, lay, sub("random"))
        r_pose = camera_poses(r_pos, seen_c)[0]
        views["random"] = evaluate_view("random", r_pose, time.perf_counter() - t, 2)

        t = time.perf_counter()
        h_pose = aimed_pose(heuristic_position(seen_c, params.views, lay), seen_c)
        views["heuristic"] = evaluate_view("heuristic", h_pose, time.perf_counter() - t, 3)

        t = time.perf_counter()
        o_pos = sample_positions(ev.oracle_views, seen_c, params.views, lay, sub("oracle"))
        o_poses = camera_poses(o_pos, seen_c)
        o_scores = [score(world.observe(p), 100 + i) for i, p in enumerate(o_poses)]
        o_best = o_poses[int(np.argmax(o_scores))]
        views["oracle"] = evaluate_view("oracle", o_best, time.perf_counter() - t, 4)

        extra = []
        if job.extra_views:
            x_pos = sample_positions(job.extra_views, centre, params.views, lay, sub("extra"))
            for i, p in enumerate(camera_poses(x_pos, centre)):
                extra.append(evaluate_view(f"extra{i}", p, 0.0, 200 + i))

        label_err = None
        opt = job.optima.get(obj.object_id) if predicted else None
        if opt is not None and opt.get("status") in ("ok", "fallback"):
            # as the samples' labels: the optimum in the object frame, unscaled (Eq. 1)
            p_obj = np.asarray(opt["position"], dtype=np.float64)
            t_best = best_position(centre, obj_pose0[3:], p_obj)
            label_err = float(np.linalg.norm(opt_pose[:3] - t_best))

        plot = None
        if trial < PLOT_TRIALS:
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
    )


def _trial_task(args: tuple[Job, str, int]) -> TrialResult:
    job, group, trial = args
    return run_trial(job, group, trial)


def _task(args: tuple) -> Any:
    """One dask task: a trial ("trial", job, group, i) or a declutter round ("declutter", job, k).
    Both kinds go through one map_items call, so the workers (and their caches) start once."""
    if args[0] == "trial":
        return _trial_task(args[1:])
    return _declutter_task(args[1:])


# ---- decluttering ------------------------------------------------------------------------------
def _park_object(world: World, i: int, slot: int) -> None:
    """Take object ``i`` out of the scene: far away, weightless, at rest."""
    import mujoco

    m, d = world.model, world.data
    bid = m.body(world.body_name(i)).id
    qa = int(m.jnt_qposadr[m.body_jntadr[bid]])
    da = int(m.jnt_dofadr[m.body_jntadr[bid]])
    d.qpos[qa : qa + 3] = np.array(OBJECT_PARK) + np.array([0.3 * slot, 0.0, 0.0])
    d.qpos[qa + 3 : qa + 7] = (1.0, 0.0, 0.0, 0.0)
    d.qvel[da : da + 6] = 0.0
    m.body_gravcomp[bid] = 1.0
    mujoco.mj_forward(m, d)


def run_declutter(job: Job, round_: int, detector: DetectFn | None = None, executor=None) -> dict:
    """One declutter round, initial and optimized runs from the same S0: attempt logs + counts."""
    from pipeline.dataset.samples import object_pose
    from pipeline.grasps import physics
    from pipeline.metrics import declutter_counts
    from pipeline.sim.scene import Placement

    params = job.params
    detector = detector or DETECTORS[params.evaluate.detectors[0]]
    executor = executor or _default_executor()
    rng = item_rng(params.seed, "evaluate", "declutter", round_)
    cat = job.catalog()
    pool = sorted({i for g in job.groups.values() for i in g})
    picks = rng.choice(pool, size=DECLUTTER_OBJECTS, replace=len(pool) < DECLUTTER_OBJECTS)
    placements = []
    for slot, j in enumerate(picks):
        pose = object_pose(params, job.rest(int(j)), 1.0, cat[int(j)], rng)
        pose[0] += (slot - (DECLUTTER_OBJECTS - 1) / 2) * DECLUTTER_SPACING_M
        placements.append(Placement(cat[int(j)], pose[:3], pose[3:], 1.0))
    t_round = time.perf_counter()
    world = World(params, placements)
    gravcomp0 = world.model.body_gravcomp.copy()
    sub = functools.partial(item_rng, params.seed, "evaluate", "declutter", round_)
    try:
        cam0 = initial_camera(world.centre(DECLUTTER_OBJECTS // 2), params, world.layout, rng)
        net = _loaded_model(job.checkpoint, params)
        out = {}
        for run in ("initial", "optimized"):
            world.reset()
            world.model.body_gravcomp[:] = gravcomp0
            log: list[tuple[str, bool]] = []
            for i in range(DECLUTTER_OBJECTS):
                fails = 0
                while fails < DECLUTTER_MAX_FAILS:
                    attempt = len(log)
                    view = world.observe(cam0, target=i, from_s0=False)
                    if run == "optimized":
                        seen_c = estimated_centre(view, params)
                        pose, _, _ = predict_view(
                            net, view, seen_c, params, world.layout, sub(run, i, attempt)
                        )
                        view = world.observe(pose, target=i, from_s0=False)
                    g = detector(view, sub("detect", run, i, attempt), params)
                    done = world.execute(view, g, 1, executor, target=i, reset=False)
                    ok = bool(done and done[0][0])
                    log.append((world.body_name(i), ok))
                    if ok:
                        _park_object(world, i, i)
                    else:
                        fails += 1
                    physics.park(world.model, world.data)
                    physics.settle(world.model, world.data, SETTLE_STEPS // 2)
                    if ok:
                        break
            c = declutter_counts(log, DECLUTTER_OBJECTS)
            out[run] = {
                "attempts": c.attempts,
                "successes": c.successes,
                "objects": c.objects,
                "removed": c.removed,
            }
    finally:
        world.model.body_gravcomp[:] = gravcomp0
        world.close()
    out["round_s"] = time.perf_counter() - t_round
    return out


def _declutter_task(args: tuple[Job, int]) -> dict:
    job, round_ = args
    return run_declutter(job, round_)


# ---- aggregation -------------------------------------------------------------------------------
def method_counts(results: Sequence[TrialResult], method: str, detector: str, top_n: int):
    from pipeline.metrics import counts_from_outcomes

    return counts_from_outcomes([r.views[method].outcomes[detector] for r in results], top_n)


def aggregate(results: Sequence[TrialResult], declutter: Sequence[dict], params: Params) -> dict:
    """Metrics JSON (see the module doc and ``reports/evaluate.md``) from trial results."""
    from pipeline.metrics import paired_bootstrap, spearman, sr1, sr5

    ev = params.evaluate
    out: dict[str, Any] = {}
    ci: dict[str, Any] = {}
    corr: dict[str, Any] = {}
    reasons: dict[str, Any] = {}
    for det in ev.detectors:
        out[det], ci[det], reasons[det] = {}, {}, {}
        for group in GROUPS:
            rs = [r for r in results if r.group == group]
            if not rs:
                continue
            out[det][group], ci[det][group], reasons[det][group] = {}, {}, {}
            base = method_counts(rs, "initial", det, ev.top_n)
            for m in METHODS:
                c = method_counts(rs, m, det, ev.top_n)
                out[det][group][m] = {
                    "sr1": sr1(c),
                    "sr5": sr5(c),
                    "travel_m": float(np.mean([r.views[m].travel_m for r in rs])),
                    "decision_s": float(np.mean([r.views[m].decision_s for r in rs])),
                }
                reasons[det][group][m] = dict(
                    sorted(Counter(x for r in rs for x in r.views[m].reasons[det]).items())
                )
                if m != "initial":
                    boot = paired_bootstrap(
                        base,
                        c,
                        item_rng(params.seed, "evaluate", "bootstrap", det, group, m),
                        ev.bootstrap,
                    )
                    ci[det][group][m] = {
                        k: {"diff": v.diff, "low": v.low, "high": v.high} for k, v in boot.items()
                    }
        views = [v for r in results for v in (*r.views.values(), *r.extra)]
        q = np.array([v.quality for v in views])
        s = np.array([sum(v.outcomes[det]) / ev.top_n for v in views])
        rho, p = spearman(q, s) if np.ptp(q) > 0 and np.ptp(s) > 0 else (float("nan"), 1.0)
        corr[det] = {
            "rho": None if math.isnan(rho) else rho,
            "p": p,
            "n_views": len(views),
            "quality": params.scoring.quality,
        }
    out["ci"] = ci
    out["correlation"] = corr
    out["reasons"] = reasons
    out["clamps"] = {
        g: {
            "clamped": sum(r.clamped for r in results if r.group == g),
            "no_prediction": sum(not r.predicted for r in results if r.group == g),
            "trials": sum(r.group == g for r in results),
        }
        for g in GROUPS
    }
    errs = [r.label_error_m for r in results if r.label_error_m is not None]
    out["label_error_m"] = {"mean": float(np.mean(errs)) if errs else None, "n": len(errs)}
    dec: dict[str, Any] = {"rounds": len(declutter)}
    for run in ("initial", "optimized"):
        tot: Counter = Counter()
        for d in declutter:
            tot.update(d[run])
        dec[run] = {
            **{k: int(tot[k]) for k in ("attempts", "successes", "objects", "removed")},
            "gsr": 100.0 * tot["successes"] / tot["attempts"] if tot["attempts"] else 0.0,
            "dr": 100.0 * tot["removed"] / tot["objects"] if tot["objects"] else 0.0,
        }
    out["declutter"] = dec
    timer_keys = sorted({k for r in results for k in r.timers})
    out["timing"] = {
        "trials": len(results),
        **{
            f"mean_{k}": float(np.mean([r.timers.get(k, 0.0) for r in results])) for k in timer_keys
        },
    }
    return out


def _finite(obj: Any) -> Any:
    """JSON-safe: NaN/inf -> None (write_json refuses NaN)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# ---- entry point -------------------------------------------------------------------------------
def prepare_job(
    params: Params, checkpoint: Path | str, optima: Mapping[str, Any], repo_root: Path | str = "."
) -> Job:
    """Validate inputs before any trial runs: checkpoint vs model config, detectors, groups."""
    from pipeline.inference import load_model

    load_model(checkpoint, params.model)  # MvpError: missing, foreign or other model config
    resolve_detectors(params.evaluate.detectors)
    cat = _catalog(params.objects.model_dump_json(), str(repo_root))
    groups = {g: tuple(i for i, o in enumerate(cat) if o.group == g) for g in GROUPS}
    groups = {g: v for g, v in groups.items() if v}
    if not groups:
        raise MvpError("objects: the catalog is empty; check objects.mesh_dir")
    n_views = len(METHODS) * params.evaluate.trials * len(groups)
    extra = max(
        0,
        math.ceil(
            (params.evaluate.correlation_views - n_views) / (params.evaluate.trials * len(groups))
        ),
    )
    return Job(params, str(checkpoint), str(repo_root), dict(optima), groups, extra, cat)


def evaluate(
    params: Params,
    checkpoint: Path | str,
    optima: Mapping[str, Any],
    compute: ComputeConfig,
    repo_root: Path | str = ".",
) -> tuple[dict, list[TrialResult]]:
    """Run every trial and declutter round; returns (metrics, trial results in trial order)."""
    from pipeline.parallel import map_items

    job = prepare_job(params, checkpoint, optima, repo_root)
    ev = params.evaluate
    t = time.perf_counter()
    tasks: list[tuple] = [("trial", job, g, i) for g in job.groups for i in range(ev.trials)]
    tasks += [("declutter", job, k) for k in range(ev.declutter_rounds)]
    done = map_items(_task, tasks, compute, desc="evaluate (trials + declutter rounds)")
    n_trials = len(tasks) - ev.declutter_rounds
    results, declutter = done[:n_trials], done[n_trials:]
    metrics = aggregate(results, declutter, params)
    metrics["timing"].update(
        {
            "wall_s": time.perf_counter() - t,
            "mean_declutter_round_s": float(np.mean([d["round_s"] for d in declutter]))
            if declutter
            else 0.0,
            "workers": compute.workers if compute.scheduler != "synchronous" else 1,
            "extra_views_per_trial": job.extra_views,
        }
    )
    return _finite(metrics), results


# ---- report and plots --------------------------------------------------------------------------
LABELS = {
    "initial": "Initial",
    "optimized": "**Optimized (MVPNet)**",
    "optimized_aimed": "**Optimized, aimed (MVPNet Δt, look-at the estimated centre)**",
    "random": "Random relook",
    "heuristic": "Heuristic (frontal, high)",
    "oracle": "Oracle (quality search)",
}


def _fmt(x: Any, nd: int = 1) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def report_markdown(metrics: dict, params: Params) -> str:
    """The paper's Table I (+ baselines, CIs, correlation, declutter) as markdown."""
    ev = params.evaluate
    groups = [g for g in GROUPS if any(g in metrics[d] for d in ev.detectors)]
    lines = [
        "# Evaluation (paper Procedure 1, MuJoCo)",
        "",
        f"{ev.trials} trials per group, top-{ev.top_n} grasps executed per view, seed "
        f"{params.seed}. SR in %; travel = camera distance from the initial view (m); decision = "
        "time to choose the view (s).",
        "",
        "## Table I: SR-5 / SR-1 by detector and viewpoint",
        "",
    ]
    head = (
        "| Detector | Viewpoint | "
        + " | ".join(f"{g.title()} SR-5 | {g.title()} SR-1" for g in groups)
        + " | travel (m) | decision (s) |"
    )
    lines += [head, "|" + "---|" * (head.count("|") - 1)]
    for det in ev.detectors:
        for m in METHODS:
            cells = []
            for g in groups:
                r = metrics[det][g][m]
                cells += [_fmt(r["sr5"]), _fmt(r["sr1"])]
            tr = np.mean([metrics[det][g][m]["travel_m"] for g in groups])
            dc = np.mean([metrics[det][g][m]["decision_s"] for g in groups])
            lines.append(
                f"| {det} | {LABELS[m]} | " + " | ".join(cells) + f" | {tr:.3f} | {dc:.3f} |"
            )
    lines += [
        "",
        "## Paired bootstrap: method − initial (percentage points, 95 % CI)",
        "",
        "| Detector | Group | Method | ΔSR-5 [CI] | ΔSR-1 [CI] |",
        "|---|---|---|---|---|",
    ]
    for det in ev.detectors:
        for g in groups:
            for m, d in metrics["ci"][det][g].items():
                s5, s1 = d["sr5"], d["sr1"]
                lines.append(
                    f"| {det} | {g} | {m} | {s5['diff']:+.1f} [{s5['low']:+.1f}, {s5['high']:+.1f}]"
                    f" | {s1['diff']:+.1f} [{s1['low']:+.1f}, {s1['high']:+.1f}] |"
                )
    lines += [
        "",
        f"## View quality (`{params.scoring.quality}`) vs physical SR-5",
        "",
        "| Detector | Spearman ρ | p | views |",
        "|---|---|---|---|",
    ]
    for det, c in metrics["correlation"].items():
        lines.append(f"| {det} | {_fmt(c['rho'], 3)} | {c['p']:.2g} | {c['n_views']} |")
    cl = metrics["clamps"]
    lines += [
        "",
        "Optimized views clamped into the admissible region: "
        + ", ".join(
            f"{g} {cl[g]['clamped']}/{cl[g]['trials']} (no prediction: {cl[g]['no_prediction']})"
            for g in groups
        )
        + ".",
    ]
    le = metrics["label_error_m"]
    if le["n"]:
        lines.append(
            f"Mean distance of the predicted position from the Eq. 1 optimum: "
            f"{100 * le['mean']:.1f} cm over {le['n']} trials."
        )
    dec = metrics["declutter"]
    lines += [
        "",
        f"## Table VIII: decluttering ({dec['rounds']} rounds of {DECLUTTER_OBJECTS} "
        f"objects, detector {ev.detectors[0]})",
        "",
        "| Viewpoint | GSR (%) | DR (%) | attempts | removed |",
        "|---|---|---|---|---|",
    ]
    for run in ("initial", "optimized"):
        d = dec[run]
        lines.append(
            f"| {LABELS[run]} | {_fmt(d['gsr'])} | {_fmt(d['dr'])} | {d['attempts']} "
            f"| {d['removed']}/{d['objects']} |"
        )
    t = metrics["timing"]
    lines += [
        "",
        "## Cost",
        "",
        f"{t['trials']} trials + {dec['rounds']} declutter rounds in {t.get('wall_s', 0):.1f} s "
        "wall on "
        f"{t.get('workers', 1)} worker(s): {t.get('mean_trial_s', 0):.2f} s per trial "
        f"(render {t.get('mean_render_s', 0):.2f}, quality {t.get('mean_quality_s', 0):.2f}, "
        f"detect {t.get('mean_detect_s', 0):.2f}, physics {t.get('mean_physics_s', 0):.2f} s"
        f" for {t.get('mean_grasps', 0):.0f} grasps).",
        "",
    ]
    return "\n".join(lines)


def _draw_grasp(ax, pose: np.ndarray, width: float, K, colour: str) -> None:
    """Project the hand's boxes (gripper.hand_boxes at ``width``, camera frame) as outlines."""
    from pipeline.grasps import gripper
    from pipeline.sim.camera import project

    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    for box in gripper.hand_boxes(width):
        corners = np.asarray(box.center) + signs * np.asarray(box.half)  # (8, 3) grasp frame
        cam = corners @ pose[:3, :3].T + pose[:3, 3]
        if np.any(cam[:, 2] <= 0.01):
            continue
        uv, _ = project(cam, K)
        for a, b in edges:
            ax.plot(uv[[a, b], 0], uv[[a, b], 1], color=colour, lw=1.0)


def write_plots(results: Sequence[TrialResult], params: Params, out_dir: Path) -> list[str]:
    """PNG per plotted trial: initial vs optimized depth, target mask, best grasp outline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.sim.camera import Intrinsics

    K = Intrinsics.from_config(params.camera)
    written = []
    for r in results:
        if r.plot is None:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.0))
        for ax, name in zip(axes, ("initial", "optimized"), strict=True):
            p = r.plot[name]
            d = np.where(p["mask"] | (p["depth"] < params.camera.far_m * 0.999), p["depth"], np.nan)
            ax.imshow(d, cmap="gray_r")
            ax.imshow(np.ma.masked_where(~p["mask"], p["mask"]), cmap="autumn", alpha=0.45)
            if p["best"] is not None:
                ok = bool(p["outcomes"] and p["outcomes"][0])
                _draw_grasp(ax, p["best"][0], p["best"][1], K, "lime" if ok else "red")
            ax.set_xlim(0, K.width)
            ax.set_ylim(K.height, 0)
            ax.set_title(
                f"{name}: {sum(p['outcomes'])}/{params.evaluate.top_n} ({r.plot['detector']})",
                fontsize=9,
            )
            ax.axis("off")
        fig.suptitle(f"{r.group} trial {r.trial}, object {r.object_id}", fontsize=9)
        fig.tight_layout()
        name = f"{r.group}_{r.trial:03d}.png"
        fig.savefig(out_dir / name, dpi=100)
        plt.close(fig)
        written.append(name)
    return written


def write_outputs(
    metrics: dict,
    results: Sequence[TrialResult],
    params: Params,
    metrics_path: Path,
    report_path: Path,
    plots_dir: Path,
) -> None:
    """Write ``metrics/evaluate.json``, ``reports/evaluate.md`` and ``plots/evaluate/``."""
    from pipeline.io import atomic_dir, atomic_file, write_json

    with atomic_dir(plots_dir) as tmp:
        write_plots(results, params, tmp)
    with atomic_file(report_path) as tmp:
        tmp.write_text(report_markdown(metrics, params))
    write_json(metrics_path, metrics)
