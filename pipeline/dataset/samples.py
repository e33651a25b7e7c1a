"""Domain-randomised training samples (paper §III-A-2, §III-B), stage ``samples``.

Each sample draws, from a generator keyed by (seed, "samples", index, attempt): a similar object
whose optimum is usable, its pose in the compartment (position jitter, yaw within
``samples.yaw_deg`` of the canonical resting pose, a scale level), optional distractors, lighting
(diffuse intensity and direction of each light) and colours (every geom's RGB jittered; these
touch only the optional RGB, stored with ``samples.rgb``, and come from their own generator), and an initial admissible camera facing the object with small random
orientation offsets.  The rendered target mask and masked cloud are preprocessed exactly as at
inference (:func:`pipeline.dataset.preprocess.preprocess_observation`), and the label is paper Eq. 2 with
t_best from Eq. 1 (``samples.label``: eq1, yaw, world), or with ``samples.label: scene`` the best
of ``samples.scene_views`` views scored in the sample's own scene (:func:`scene_candidates`,
docs/scene_labels.md).  ``samples.scene_scores`` stores those candidates and their scores with any
label, for a ``model.critic`` head (docs/critic.md).  A draw is rejected (and counted) when t_best leaves the admissible region,
the target is out of view or its mask is empty (or, for scene, no candidate scores above 0); then
the next attempt is drawn.

All randomised objects live in one compiled "pool" scene per worker (every similar object at
every scale level, parked out of sight); a sample moves its objects into place through their
free joints, so one GL context serves every sample.  Arrays are created at their final size by
the parent and each dask task writes whole shards (never two writers on one shard:
zarr-python #3514).
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import ComputeConfig, Params
from pipeline.dataset.preprocess import MIN_MASK_PIXELS
from pipeline.errors import MvpError
from pipeline.geometry import (
    best_position,
    delta_pose,
    quat_mul,
    quat_to_matrix,
    target_orientation,
    yaw_quat,
)
from pipeline.rng import Stream, item_rng

PARK_Z = -5.0


@dataclass
class Draw:
    """One accepted sample."""

    mask: np.ndarray
    points: np.ndarray
    delta_t: np.ndarray
    delta_q: np.ndarray
    cam_pose: np.ndarray
    obj_pose: np.ndarray
    p_cam_obj: np.ndarray
    object_index: int
    rejected: Counter
    rgb: np.ndarray | None = None  # (M, M, 3) u1, only with samples.rgb
    scene_dt: np.ndarray | None = None  # (K, 3) f4, only with samples.scene_scores
    scene_score: np.ndarray | None = None  # (K,) f4, only with samples.scene_scores


def usable_objects(optima: dict[str, Any], similar_ids: list[str]) -> tuple[list[str], dict]:
    """Similar objects with status ok/fallback, and the excluded ones with their reasons."""
    keep, excluded = [], {}
    for oid in similar_ids:
        o = optima.get(oid)
        if o is None:
            excluded[oid] = "no optimum in optima.json (rerun dvc repro optimum)"
        elif o.get("status") not in ("ok", "fallback"):
            excluded[oid] = f"optimum {o.get('status')}: {o.get('reason', '')}".strip()
        else:
            keep.append(oid)
    return keep, excluded


def scale_levels(params: Params) -> np.ndarray:
    lo, hi = params.samples.scale_range
    return np.linspace(lo, hi, params.samples.scale_levels) if hi > lo else np.array([lo])


class Pool:
    """A worker's compiled pool scene + renderer (built once per process, lazily)."""

    _cache: dict[str, Pool] = {}

    def __init__(self, params: Params, object_ids: list[str]):
        from pipeline.render import ViewRenderer, canonical_pose
        from pipeline.sim.catalog import build_catalog
        from pipeline.sim.scene import Placement, build_spec, object_geom_ids

        catalog = {o.object_id: o for o in build_catalog(params.objects)}
        self.objects = [catalog[i] for i in object_ids]
        self.rest = [canonical_pose(o, params.scene, params.camera) for o in self.objects]
        self.levels = scale_levels(params)
        placements, self.body_of = [], {}
        for j, o in enumerate(self.objects):
            for s_i, s in enumerate(self.levels):
                self.body_of[(j, s_i)] = len(placements)
                park = np.array([3.0 + 0.3 * len(placements), 3.0, PARK_Z])
                placements.append(Placement(o, park, self.rest[j][3:], float(s)))
        self.model = build_spec(params.scene, params.camera, placements).compile()
        self.renderer = ViewRenderer(self.model, params.camera, rgb=params.samples.rgb)
        self.geoms = [object_geom_ids(self.model, b) for b in range(len(placements))]
        self.qpos0 = self.model.qpos0.copy()
        self.base_rgba = self.model.geom_rgba.copy()
        self.base_light_dir = self.model.light_dir.copy()

    @classmethod
    def get(cls, params: Params, object_ids: list[str]) -> Pool:
        key = hashlib.sha256(
            (params.model_dump_json() + json.dumps(object_ids)).encode()
        ).hexdigest()
        if key not in cls._cache:
            cls._cache.clear()
            cls._cache[key] = Pool(params, object_ids)
        return cls._cache[key]

    def quality(self, params: Params):
        """``scoring.quality``'s function, resolved once per pool (``samples.label: scene``)."""
        if not hasattr(self, "_quality"):
            from pipeline.quality import get_quality

            self._quality = get_quality(params.scoring.quality, params)
        return self._quality

    def candidate_view(
        self,
        params: Params,
        body: int,
        obj,
        scale: float,
        pose: np.ndarray,
        cam: np.ndarray,
        k: int,
    ):
        """The pool scene as placed, rendered from ``cam`` (7,) and split as the render stage splits
        a view, as quality functions see it (``pipeline.quality.scene_view``): the one renderer of
        ``samples.label: scene``'s candidates and ``scripts/scene_label_noise.py``'s."""
        from pipeline.quality import scene_view
        from pipeline.render import split_observation
        from pipeline.sim.camera import Intrinsics
        from pipeline.sim.layout import Layout

        K = Intrinsics.from_config(params.camera)
        centre = np.asarray(pose[:3], dtype=np.float64)
        obs = self.renderer.render(cam)
        centre_cam = quat_to_matrix(cam[3:]).T @ (centre - cam[:3])
        obj_pts, scene_pts, _ = split_observation(
            obs, K, self.geoms[body], centre_cam, params.render, params.camera.far_m
        )
        table_z = Layout.from_config(params.scene).table_z
        return scene_view(obj, scale, pose, K.as_dict(), table_z, obj_pts, scene_pts, cam, k)

    def appearance(self, cfg, rng: np.random.Generator) -> None:
        """Randomise lights (diffuse intensity, direction) and every geom's colour.

        The depth and segmentation pass ignores both, so only the optional RGB changes."""
        m = self.model
        for i in range(m.nlight):
            m.light_diffuse[i] = rng.uniform(*cfg.light_intensity) * rng.uniform(0.85, 1.0, 3)
            axis = rng.normal(size=3)
            ang = np.radians(rng.uniform(0.0, cfg.light_dir_deg))
            d = self.base_light_dir[i] + np.tan(ang) * np.cross(axis, self.base_light_dir[i])
            m.light_dir[i] = d / np.linalg.norm(d)
        jitter = rng.uniform(-cfg.colour_jitter, cfg.colour_jitter, size=(m.ngeom, 3))
        m.geom_rgba[:, :3] = np.clip(self.base_rgba[:, :3] + jitter, 0.0, 1.0)

    def place(self, bodies: dict[int, np.ndarray]) -> None:
        """Move pool bodies to 7-vector poses (others parked) and update kinematics."""
        import mujoco

        d = self.renderer.data
        d.qpos[:] = self.qpos0
        for b, pose in bodies.items():
            d.qpos[7 * b : 7 * b + 7] = pose
        mujoco.mj_kinematics(self.model, d)


def object_pose(params: Params, rest: np.ndarray, scale: float, obj, rng) -> np.ndarray:
    """Randomised resting pose (7,) inside the compartment: xy jitter, yaw, scale."""
    from pipeline.sim.layout import Layout
    from pipeline.sim.scene import rest_height

    cfg = params.samples
    lay = Layout.from_config(params.scene)
    yaw = np.radians(rng.uniform(-cfg.yaw_deg, cfg.yaw_deg))
    q = quat_mul(yaw_quat(yaw), rest[3:])
    q = q / np.linalg.norm(q)
    xy = lay.object_xy() + rng.uniform(*cfg.position_jitter_m, size=2)
    z = lay.table_z + rest_height(obj, q, scale)
    return np.concatenate([xy, [z], q])


def draw_distractors(
    params: Params,
    others: Sequence[int],
    rest_of: Callable[[int], np.ndarray],
    obj_of: Callable[[int], Any],
    rng: np.random.Generator,
) -> list[tuple[int, np.ndarray]]:
    """The distractors beside a target: ``min(samples.distractors, len(others))`` draws of
    (candidate index, pose (7,) world) from ``others`` (with replacement), alternately left and
    right of the target's slot (x +-9 cm, +2 cm per pair) and up to 5 cm deeper (y), each an
    :func:`object_pose` at scale 1.  The one drawer of the samples stage and the evaluation
    (same draws from the same generator state, in the same order).

    rest_of(k): (7,) canonical resting pose of candidate ``k``; obj_of(k): its catalog object.
    """
    out = []
    for d in range(min(params.samples.distractors, len(others))):
        k = others[int(rng.integers(len(others)))]
        side = -1.0 if d % 2 == 0 else 1.0
        dpose = object_pose(params, rest_of(k), 1.0, obj_of(k), rng)
        dpose[0] += side * (0.09 + 0.02 * (d // 2))
        dpose[1] += rng.uniform(0.0, 0.05)
        out.append((k, dpose))
    return out


def initial_camera(
    centre: np.ndarray, params: Params, layout, rng: np.random.Generator
) -> np.ndarray:
    """(7,) initial camera (world, OpenCV): an admissible position around ``centre`` (world,
    metres) facing it, then random minor orientation offsets (``samples.rot_offset_deg``).  The
    one drawer of the samples stage and the evaluation."""
    from pipeline.views import camera_poses, perturb_orientation, sample_positions

    cam = camera_poses(sample_positions(1, centre, params.views, layout, rng), centre)[0]
    cam[3:] = perturb_orientation(cam[3:], params.samples.rot_offset_deg, rng)
    return cam


def depth_noise(depth: np.ndarray, mask_any: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """D435-like noise: sigma grows with z^2 (~1 mm at 0.5 m), and dropout at depth edges."""
    z = depth.astype(np.float64)
    noisy = z + rng.normal(size=z.shape) * (0.004 * z**2)
    gy, gx = np.gradient(z)
    edge = np.hypot(gx, gy) > 0.02
    drop = edge & (rng.random(z.shape) < 0.5)
    noisy[drop] = 0.0
    return noisy.astype(np.float32)


def optimum_at_yaw(rec: dict[str, Any], yaw: float | None) -> np.ndarray | None:
    """(3,) the optimum (object frame, m) to carry to a pose turned ``yaw`` rad from the
    canonical one: the top-level Eq. 1 optimum for ``yaw=None``, else that of the usable yaw bin
    nearest ``yaw`` (``yaw_bins``, from several ``render.yaws_deg``).  None when unusable."""
    if yaw is None:
        if rec.get("status") not in ("ok", "fallback"):
            return None
        return np.asarray(rec["position"], dtype=np.float64)
    bins = [b for b in rec.get("yaw_bins", []) if b.get("status") in ("ok", "fallback")]
    if "yaw_bins" not in rec:
        raise MvpError(
            "samples.label: yaw needs per-yaw optima (optima.json yaw_bins): set render.yaws_deg "
            "to several yaws, e.g. [-30, -15, 0, 15, 30], and rerun `dvc repro`"
        )
    if not bins:
        return None
    d = [abs((np.radians(b["yaw_deg"]) - yaw + np.pi) % (2 * np.pi) - np.pi) for b in bins]
    return np.asarray(bins[int(np.argmin(d))]["position"], dtype=np.float64)


# samples.label values chosen among the ranked views admissible at the pose, and their pick
ADMISSIBLE_PICKS = {"eq1_admissible": "best", "eq1_nearest": "nearest"}


def admissible_optimum(
    rec: dict[str, Any], pose: np.ndarray, views_cfg, layout, pick: str = "best"
) -> np.ndarray | None:
    """(3,) the optimum (object frame) of ``samples.label: eq1_admissible`` (``pick`` best) or
    ``eq1_nearest`` (``pick`` nearest) at ``pose``, or None when no candidate is admissible.
    The candidates are the canonical optimum and then the object's ``ranked`` canonical views;
    a candidate is admissible when its Eq. 1 position at ``pose`` is (the angular and distance
    ranges and a clear sight line to the object, from the compartment's walls at this pose).
    best: the best-scoring admissible candidate; nearest: the admissible candidate whose Eq. 1
    position lies nearest the optimum's, so that the label moves as little as the scored views
    allow where the optimum leaves the region.  Both are the canonical optimum itself whenever
    that is admissible (docs/admissible_labels.md)."""
    from pipeline.views import admissible

    if pick not in ADMISSIBLE_PICKS.values():
        picks = " or ".join(ADMISSIBLE_PICKS.values())
        raise MvpError(f"admissible_optimum: pick must be {picks}, not {pick!r}")
    if rec.get("status") not in ("ok", "fallback"):
        return None
    if "ranked" not in rec:
        raise MvpError(
            "samples.label: eq1_admissible and eq1_nearest need each object's ranked views "
            "(optima.json ranked, written since session 33): rerun `dvc repro optimum`"
        )
    first = np.asarray(rec["position"], dtype=np.float64)
    cands = [first, *np.asarray(rec["ranked"]["positions"], dtype=np.float64).reshape(-1, 3)]
    P = np.stack(cands)
    t = np.stack([best_position(pose[:3], pose[3:], p) for p in P])  # Eq. 1 for each
    ok = np.flatnonzero(admissible(t, pose[:3], views_cfg, layout))
    if not len(ok):
        return None
    if pick == "nearest":  # the first nearest on ties (argmin), so the optimum when admissible
        return P[ok[int(np.argmin(np.linalg.norm(t[ok] - t[0], axis=1)))]].copy()
    return P[ok[0]].copy()


def label_optimum(
    rec: dict[str, Any], pose: np.ndarray | None, rest: np.ndarray | None, label: str
) -> np.ndarray | None:
    """(3,) the optimum (object frame) a label at object ``pose`` is built from:
    ``samples.label`` eq1 = the canonical optimum (paper Eq. 1); yaw = that of the yaw bin nearest
    the pose's turn about world z from the canonical resting pose ``rest``; world = the canonical
    optimum re-expressed in the frame of ``pose`` so that Eq. 1 puts it at the same world offset
    from the object as at ``rest``: ``R(pose)ᵀ R(rest) p`` (docs/yaw_labels.md).
    The one chooser of the samples stage and the evaluation's ``label`` methods."""
    from pipeline.geometry import relative_yaw

    if label == "eq1":  # pose and rest are not needed
        return optimum_at_yaw(rec, None)
    if label == "scene":
        raise MvpError(
            "samples.label: scene is chosen in each sample's scene (scene_candidates), not read from "
            "optima.json"
        )
    if label in ADMISSIBLE_PICKS:
        raise MvpError(
            f"samples.label: {label} depends on the admissible region at the pose: "
            "use admissible_optimum"
        )
    if pose is None or rest is None:
        raise MvpError(
            f"samples.label: {label} needs the object's pose and its canonical rest pose"
        )
    if label == "world":
        p = optimum_at_yaw(rec, None)
        if p is None:
            return None
        R, R_rest = quat_to_matrix(pose[3:]), quat_to_matrix(rest[3:])
        return R.T @ (R_rest @ p)
    return optimum_at_yaw(rec, relative_yaw(pose[3:], rest[3:]))


def scene_candidates(
    params: Params,
    pool: Pool,
    body: int,
    obj,
    scale: float,
    pose: np.ndarray,
    layout,
    quality_fn,
    index: int,
    attempt: int,
) -> tuple[np.ndarray, np.ndarray]:
    """``samples.scene_views`` admissible views of the sample's own scene (the object at
    ``pose``, its distractors, the compartment's walls) and their quality: (cams (K, 7) world,
    scores (K,)).  Each is rendered, split as the render stage splits a view and scored by
    ``scoring.quality``: the evaluation's oracle, aimed at the true centre
    (docs/scene_labels.md).  The stream ``samples-scene`` keyed by (index, attempt[, k]), so the
    other arrays' draws do not move."""
    from pipeline.quality import mean_quality
    from pipeline.views import camera_poses, sample_positions

    centre = np.asarray(pose[:3], dtype=np.float64)
    rng = item_rng(params.seed, Stream.SAMPLES_SCENE, index, attempt)
    cams = camera_poses(
        sample_positions(params.samples.scene_views, centre, params.views, layout, rng), centre
    )
    scores = np.zeros(len(cams), dtype=np.float64)
    for k, cam in enumerate(cams):
        view = pool.candidate_view(params, body, obj, scale, pose, cam, k)
        q_rng = item_rng(params.seed, Stream.SAMPLES_SCENE, index, attempt, k)
        scores[k] = mean_quality(quality_fn, view, q_rng, params.scoring)
    return np.asarray(cams, dtype=np.float64), scores


def scene_best(cams: np.ndarray, scores: np.ndarray) -> np.ndarray | None:
    """(3,) ``samples.label: scene``'s t_best (world): the best-scoring candidate's position,
    the first best on ties; None when no view scores above 0."""
    k = int(np.argmax(scores))
    return cams[k, :3].copy() if scores[k] > 0.0 else None


def at_wall(rec: dict[str, Any], pose: np.ndarray, views_cfg, layout) -> bool:
    """Whether ``pose`` is a wall pose for the object of optima record ``rec``: Eq. 1 carries
    its canonical optimum out of the admissible region there (the angular and distance ranges,
    or the compartment's walls block the sight line), so ``samples.label: eq1`` rejects the
    draw and ``eq1_admissible`` / ``eq1_nearest`` re-rank it."""
    from pipeline.views import admissible

    t = best_position(pose[:3], pose[3:], np.asarray(rec["position"], dtype=np.float64))
    return not bool(admissible(t[None], pose[:3], views_cfg, layout)[0])


def wall_sample(params: Params, index: int) -> bool:
    """Whether sample ``index`` must be drawn at a wall pose (``samples.wall_share``; the others
    must not be): a draw of its own stream, so the choice moves no other array's draws."""
    share = params.samples.wall_share
    return share > 0 and bool(item_rng(params.seed, Stream.SAMPLES_WALL, index).random() < share)


def draw_sample(params: Params, pool: Pool, optima: dict[str, Any], index: int) -> Draw:
    """The sample at global ``index``: redraws until accepted (at most samples.max_draws).
    With ``samples.wall_share`` a draw is also rejected (``wall_share``) when it is a wall pose
    and the sample must not be one, or the other way round (:func:`wall_sample`)."""
    from pipeline.dataset.preprocess import preprocess_observation, resize_rgb
    from pipeline.sim.camera import Intrinsics, backproject
    from pipeline.sim.layout import Layout
    from pipeline.views import admissible

    cfg = params.samples
    lay = Layout.from_config(params.scene)
    K = Intrinsics.from_config(params.camera)
    rejected: Counter = Counter()
    n_obj = len(pool.objects)
    want_wall = wall_sample(params, index)
    for attempt in range(cfg.max_draws):
        rng = item_rng(params.seed, Stream.SAMPLES, index, attempt)
        j = int(rng.integers(n_obj))
        s_i = int(rng.integers(len(pool.levels)))
        obj = pool.objects[j]
        pose = object_pose(params, pool.rest[j], float(pool.levels[s_i]), obj, rng)
        if cfg.wall_share > 0 and at_wall(optima[obj.object_id], pose, params.views, lay) != (
            want_wall
        ):
            rejected["wall_share"] += 1
            continue
        if cfg.label in ADMISSIBLE_PICKS:
            p_obj = admissible_optimum(
                optima[obj.object_id], pose, params.views, lay, ADMISSIBLE_PICKS[cfg.label]
            )
            if p_obj is None:
                rejected["optimum_inadmissible"] += 1
                continue
            t_best = best_position(pose[:3], pose[3:], p_obj)  # Eq. 1
        elif cfg.label != "scene":  # scene: chosen below, once the scene is rendered
            p_obj = label_optimum(optima[obj.object_id], pose, pool.rest[j], cfg.label)
            t_best = best_position(pose[:3], pose[3:], p_obj)  # Eq. 1
            # samples.keep_walls: the label stays where Eq. 1 puts it, in the region or not
            if not cfg.keep_walls and not admissible(t_best[None], pose[:3], params.views, lay)[0]:
                rejected["optimum_inadmissible"] += 1
                continue
        bodies = {pool.body_of[(j, s_i)]: pose}
        others = [k for k in range(n_obj) if k != j]
        for k, dpose in draw_distractors(
            params, others, lambda k: pool.rest[k], lambda k: pool.objects[k], rng
        ):
            bodies.setdefault(pool.body_of[(k, len(pool.levels) // 2)], dpose)
        pool.place(bodies)
        # lighting and colours from their own stream: switching samples.rgb on leaves every
        # other array byte-identical
        pool.appearance(cfg, item_rng(params.seed, Stream.SAMPLES_APPEARANCE, index, attempt))
        cam = initial_camera(pose[:3], params, lay, rng)
        obs = pool.renderer.render(cam)
        mask = np.isin(obs.geom, pool.geoms[pool.body_of[(j, s_i)]])
        if mask.sum() < MIN_MASK_PIXELS:
            rejected["empty_mask" if not mask.any() else "out_of_view"] += 1
            continue
        depth = obs.depth
        if cfg.depth_noise:
            depth = depth_noise(depth, mask, rng)
        pts = backproject(depth, K, mask & (depth > 0))
        if len(pts) < MIN_MASK_PIXELS:
            rejected["empty_mask"] += 1
            continue
        m_small, p_small = preprocess_observation(
            mask, pts, cfg.n_points, cfg.mask_size, rng, cfg.dropout_max
        )
        rgb = resize_rgb(obs.rgb, cfg.mask_size) if cfg.rgb else None
        scene_dt = scene_score = None
        if cfg.label == "scene" or cfg.scene_scores:  # after the initial frame is used: this
            cams, scores = scene_candidates(  # renders over it
                params,
                pool,
                pool.body_of[(j, s_i)],
                obj,
                float(pool.levels[s_i]),
                pose,
                lay,
                pool.quality(params),
                index,
                attempt,
            )
            if cfg.label == "scene":
                t_best = scene_best(cams, scores)
                if t_best is None:
                    rejected["scene_unscored"] += 1
                    continue
                p_obj = quat_to_matrix(pose[3:]).T @ (t_best - pose[:3])  # Eq. 1 inverted
            if cfg.scene_scores:  # the candidates as Eq. 2's Δt from the initial camera
                R_cam = quat_to_matrix(cam[3:])
                scene_dt = ((cams[:, :3] - cam[:3]) @ R_cam).astype(np.float32)  # (K, 3)
                scene_score = scores.astype(np.float32)
        q_target = target_orientation(t_best, pose[:3])
        dt, dq = delta_pose(cam[:3], cam[3:], t_best, q_target)  # Eq. 2
        arrays = (p_small, dt, dq, cam, pose, p_obj)
        if not all(np.all(np.isfinite(a)) for a in arrays):
            rejected["non_finite"] += 1
            continue
        return Draw(
            m_small, p_small, dt, dq, cam, pose, p_obj, j, rejected, rgb, scene_dt, scene_score
        )
    if rejected["wall_share"] > cfg.max_draws // 2:  # mostly the share's own redraws
        kind = "at" if want_wall else "away from"
        raise MvpError(
            f"samples: sample {index} was rejected {cfg.max_draws} times ({dict(rejected)}), "
            f"most for samples.wall_share ({cfg.wall_share}: it must be drawn {kind} a wall "
            "pose); raise samples.max_draws (a wall pose is about 1 in 5.5 free draws on the "
            "default objects) or lower samples.wall_share"
        )
    raise MvpError(
        f"samples: sample {index} was rejected {cfg.max_draws} times ({dict(rejected)}); "
        "check views.* against the optima (plots/views/) or raise samples.max_draws"
    )


def split_indices(params: Params) -> dict[str, np.ndarray]:
    """Global sample indices of each split (9:1 by sample by default), sorted."""
    n = params.samples.count
    n_test = int(round(n * params.samples.test_fraction))
    perm = item_rng(params.seed, Stream.SAMPLES, Stream.SPLIT).permutation(n)
    return {"train": np.sort(perm[n_test:]), "test": np.sort(perm[:n_test])}


def _shape_of(name: str, params: Params) -> tuple[tuple[int, ...], str]:
    c = params.samples
    return {
        "mask": ((c.mask_size, c.mask_size), "uint8"),
        "points": ((c.n_points, 3), "float32"),
        "delta_t": ((3,), "float32"),
        "delta_q": ((4,), "float32"),
        "cam_pose": ((7,), "float64"),
        "obj_pose": ((7,), "float64"),
        "p_cam_obj": ((3,), "float64"),
        "object_index": ((), "int32"),
        "sample_seed": ((), "int64"),
        "rgb": ((c.mask_size, c.mask_size, 3), "uint8"),
        "scene_dt": ((c.scene_views, 3), "float32"),
        "scene_score": ((c.scene_views,), "float32"),
    }[name]


def create_store(path: Path, params: Params, object_ids: list[str], intrinsics: dict) -> None:
    """Parent: create the groups and every array at its final size (sharded)."""
    import zarr

    from pipeline.dataset.schema import RGB_ARRAY, SAMPLE_ARRAYS, SCENE_ARRAYS, SPLITS

    c = params.samples
    root = zarr.open_group(str(path), mode="w", zarr_format=3)
    root.attrs.update(
        {
            "n_points": c.n_points,
            "mask_size": c.mask_size,
            "object_ids": object_ids,
            "intrinsics": intrinsics,
            "shard_size": c.shard_size,
        }
    )
    for split, idx in split_indices(params).items():
        assert split in SPLITS
        g = root.create_group(split)
        n = len(idx)
        optional = ((RGB_ARRAY,) if c.rgb else ()) + (SCENE_ARRAYS if c.scene_scores else ())
        for name in SAMPLE_ARRAYS + optional:
            tail, dtype = _shape_of(name, params)
            shard = min(c.shard_size, max(n, 1))
            chunk = shard if c.chunk_size is None else min(c.chunk_size, shard)
            shard -= shard % chunk
            g.create_array(
                name,
                shape=(n, *tail),
                dtype=dtype,
                chunks=(chunk, *tail),
                shards=(shard, *tail),
                fill_value=0,
            )


def _write_shard(task: dict[str, Any]) -> dict[str, Any]:
    """Worker: generate the samples of one shard and write them (the shard's only writer)."""
    import zarr

    params: Params = task["params"]
    pool = Pool.get(params, task["object_ids"])
    draws = [draw_sample(params, pool, task["optima"], int(i)) for i in task["indices"]]
    g = zarr.open_group(str(task["path"]), mode="r+")[task["split"]]
    lo, hi = task["lo"], task["hi"]
    cols = {
        "mask": np.stack([d.mask for d in draws]),
        "points": np.stack([d.points for d in draws]),
        "delta_t": np.stack([d.delta_t for d in draws]).astype(np.float32),
        "delta_q": np.stack([d.delta_q for d in draws]).astype(np.float32),
        "cam_pose": np.stack([d.cam_pose for d in draws]),
        "obj_pose": np.stack([d.obj_pose for d in draws]),
        "p_cam_obj": np.stack([d.p_cam_obj for d in draws]),
        "object_index": np.array([d.object_index for d in draws], dtype=np.int32),
        "sample_seed": np.asarray(task["indices"], dtype=np.int64),
    }
    if params.samples.rgb:
        cols["rgb"] = np.stack([d.rgb for d in draws])
    if params.samples.scene_scores:
        cols["scene_dt"] = np.stack([d.scene_dt for d in draws])
        cols["scene_score"] = np.stack([d.scene_score for d in draws])
    for name, arr in cols.items():
        if not np.all(np.isfinite(arr)):  # never write NaN/inf (checked per draw as well)
            raise MvpError(f"samples: non-finite values in {name} of shard {lo}:{hi}")
        g[name][lo:hi] = arr
    rejected: Counter = Counter()
    per_object: Counter = Counter()
    for d in draws:
        rejected.update(d.rejected)
        per_object[task["object_ids"][d.object_index]] += 1
    return {"rejected": dict(rejected), "per_object": dict(per_object), "n": len(draws)}


def generate_samples(
    params: Params,
    optima: dict[str, Any],
    out: Path,
    summary_path: Path,
    compute: ComputeConfig,
) -> dict[str, Any]:
    """Write ``data/samples.zarr`` and its JSON summary; returns the summary."""
    from pipeline.io import atomic_dir, write_json
    from pipeline.parallel import map_items
    from pipeline.sim.camera import Intrinsics
    from pipeline.sim.catalog import build_catalog

    catalog = build_catalog(params.objects)
    similar = [o.object_id for o in catalog if o.group == "similar"]
    usable, excluded = usable_objects(optima, similar)
    if not usable:
        raise MvpError(
            f"samples: no similar object has a usable optimum ({excluded}); fix the score/optimum "
            "stages first"
        )
    if params.samples.label == "yaw":
        flat = [k for k in usable if "yaw_bins" not in optima[k]]
        if flat:
            raise MvpError(
                f"samples.label: yaw needs per-yaw optima, but optima.json has no yaw_bins for "
                f"{len(flat)} objects (e.g. {flat[0]}): set render.yaws_deg to several yaws, e.g. "
                "[-30, -15, 0, 15, 30], and rerun `dvc repro`, or set samples.label: eq1"
            )
    splits = split_indices(params)
    with atomic_dir(out) as tmp:
        create_store(tmp, params, usable, Intrinsics.from_config(params.camera).as_dict())
        tasks = []
        size = params.samples.shard_size
        for split, idx in splits.items():
            for lo in range(0, len(idx), size):
                tasks.append(
                    {
                        "params": params,
                        "object_ids": usable,
                        "optima": {k: optima[k] for k in usable},
                        "path": str(tmp),
                        "split": split,
                        "indices": idx[lo : lo + size].tolist(),
                        "lo": lo,
                        "hi": lo + len(idx[lo : lo + size]),
                    }
                )
        results = map_items(_write_shard, tasks, compute, desc="samples (shards)")
    rejected: Counter = Counter()
    per_object: Counter = Counter()
    for r in results:
        rejected.update(r["rejected"])
        per_object.update(r["per_object"])
    summary = {
        "count": int(sum(r["n"] for r in results)),
        "splits": {k: len(v) for k, v in splits.items()},
        "per_object": dict(sorted(per_object.items())),
        "rejected": dict(sorted(rejected.items())),
        "excluded_objects": excluded,
    }
    write_json(summary_path, summary)
    return summary
