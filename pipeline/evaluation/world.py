"""Scene and world set-up of the evaluation: views, detectors, the job, the simulated world.

A trial's scene is drawn exactly as a training sample's (:func:`draw_scene`: the object of its
group, its pose from :func:`pipeline.dataset.samples.object_pose`, the distractors from
:func:`pipeline.dataset.samples.draw_distractors`); :class:`World` compiles it with the gripper,
settles it, captures S0 and renders and executes grasps from there.
"""

from __future__ import annotations

import functools
import hashlib
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import Params
from pipeline.dataset.preprocess import MIN_MASK_PIXELS  # noqa: F401 (re-exported)
from pipeline.errors import MvpError
from pipeline.geometry import quat_to_matrix, table_plane
from pipeline.grasps.types import Grasps
from pipeline.rng import Stream, item_rng

GROUPS = ("similar", "novel")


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


def _detect_contact_graspnet(view: View, rng: np.random.Generator, params: Params) -> Grasps:
    from pipeline.grasps.contact_graspnet import detect_depth

    return detect_depth(view.depth, view.mask, view.intrinsics, view.cam_pose, rng, view.table)


DETECTORS: dict[str, DetectFn] = {
    "antipodal": _detect_antipodal,
    "tsdf": _detect_tsdf,
    "contact_graspnet": _detect_contact_graspnet,  # optional extra: `make setup-cgn`
}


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


def cam_matrix(cam_pose: np.ndarray) -> np.ndarray:
    """(4, 4) world <- camera transform of a (7,) OpenCV camera pose."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(cam_pose[3:])
    T[:3, 3] = cam_pose[:3]
    return T


# ---- per-process caches (built lazily in each worker) -----------------------------------------
def _key(*parts: Any) -> str:
    return hashlib.sha256("/".join(str(p) for p in parts).encode()).hexdigest()


@functools.lru_cache(maxsize=2)
def _catalog(objects_json: str, repo_root: str) -> tuple:
    from pipeline.config import ObjectsConfig
    from pipeline.sim.catalog import build_catalog

    return tuple(build_catalog(ObjectsConfig.model_validate_json(objects_json), repo_root))


_MODELS: dict[str, Any] = {}
_RESTS: dict[str, np.ndarray] = {}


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
    """What every trial task needs (picklable; heavy objects are rebuilt per process).

    groups:       group -> indices into ``objects`` (the catalog, plus the meshes of
                  ``evaluate.novel_mesh_dir`` as the novel group when it is set)
    world_offset: (3,) the training set's mean world-frame offset of the Eq. 1 optimum from the
                  object's centre, metres (the ``world_mean`` relook), or None when unknown
    """

    params: Params
    checkpoint: str
    repo_root: str
    optima: Mapping[str, Any]
    groups: Mapping[str, tuple[int, ...]]  # group -> catalog indices
    extra_views: int = 0  # random views per trial added for the correlation
    objects: tuple = ()  # the catalog, shipped to workers (rebuilding it costs ~12 s each)
    world_offset: tuple[float, float, float] | None = None
    results_mode: bool = False  # `mvp results`: no per-view quality, no extra views
    methods: tuple[str, ...] | None = None  # the relooks run (None = every registered one)

    def catalog(self) -> tuple:
        return self.objects or _catalog(self.params.objects.model_dump_json(), self.repo_root)

    def rest(self, index: int) -> np.ndarray:
        """(7,) canonical resting pose of catalog object ``index`` (cached per process)."""
        from pipeline.render import canonical_pose

        p = self.params
        obj = self.catalog()[index]
        key = _key(
            obj.object_id, obj.mesh_path, p.scene.model_dump_json(), p.camera.model_dump_json()
        )
        if key not in _RESTS:
            _RESTS[key] = canonical_pose(obj, p.scene, p.camera)
        return _RESTS[key]


# ---- the simulated world of one trial ---------------------------------------------------------
class World:
    """One compiled scene (objects + gripper), its physics data, S0 and one renderer."""

    def __init__(self, params: Params, placements: list) -> None:
        from pipeline.grasps import physics
        from pipeline.render import ViewRenderer
        from pipeline.sim.camera import Intrinsics
        from pipeline.sim.layout import Layout
        from pipeline.sim.scene import object_geom_ids

        self.params = params
        self.layout = Layout.from_config(params.scene)
        self.scene = physics.build_scene(
            params.scene, params.camera, placements, params.evaluate.grip_force_n
        )
        self.model, self.data, self.s0 = self.scene.model, self.scene.data, self.scene.s0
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
        self.timers["renders"] += 1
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
        from pipeline.grasps.physics import execute_top

        t = time.perf_counter()
        out = execute_top(
            self.scene,
            cam_matrix(view.cam_pose),
            grasps.poses,
            grasps.widths,
            top_n,
            self.params.evaluate,
            self.body_name(target),
            executor,
            reset,
        )
        self.timers["physics_s"] += time.perf_counter() - t
        self.timers["grasps"] += len(out)
        return out


def default_executor():
    from pipeline.grasps.physics import execute_grasp

    return execute_grasp


def draw_scene(job: Job, group: str, trial: int) -> tuple[int, list, np.random.Generator]:
    """The trial's object (catalog index), placements and its setup generator (samples' draw:
    the same object pose and distractor drawer as :func:`pipeline.dataset.samples.draw_sample`)."""
    from pipeline.dataset.samples import draw_distractors, object_pose, scale_levels
    from pipeline.sim.scene import Placement

    params = job.params
    members = job.groups[group]
    rng = item_rng(params.seed, Stream.EVALUATE, group, trial)
    j = members[int(rng.integers(len(members)))]
    levels = scale_levels(params)
    scale = float(levels[int(rng.integers(len(levels)))])
    cat = job.catalog()
    pose = object_pose(params, job.rest(j), scale, cat[j], rng)
    placements = [Placement(cat[j], pose[:3], pose[3:], scale)]
    others = [k for k in members if k != j]
    for k, dpose in draw_distractors(params, others, job.rest, lambda k: cat[k], rng):
        placements.append(Placement(cat[k], dpose[:3], dpose[3:], 1.0))
    return j, placements, rng
