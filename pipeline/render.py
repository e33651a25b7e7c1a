"""Candidate-view rendering (paper §III-A-1, stage ``render``).

For each catalog object, at its canonical resting pose inside the compartment, ``render.n_views``
admissible viewpoints look at the object centre with no roll; each is rendered (depth +
segmentation), the object's pixels are back-projected into a fixed-size object cloud, and the
non-object points near the object (table, walls) into a voxelised scene cloud, both in the camera
frame.  Objects are independent dask tasks; the parent writes the Zarr store atomically.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import CameraConfig, ComputeConfig, Params, RenderConfig, SceneConfig
from pipeline.errors import MvpError
from pipeline.geometry import voxelise
from pipeline.sim.camera import Intrinsics, backproject
from pipeline.sim.catalog import CatalogObject

os.environ.setdefault("MUJOCO_GL", "egl")


def stable_int(*parts: Any) -> int:
    """A stable 63-bit integer from strings/ints: keys for np.random.default_rng."""
    h = hashlib.sha256("/".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(h[:8], "little") >> 1


def item_rng(seed: int, stage: str, *item: Any) -> np.random.Generator:
    """Generator keyed by (seed, stage, item): independent of workers and scheduling order."""
    return np.random.default_rng([seed, stable_int(stage, *item)])


@dataclass
class Observation:
    depth: np.ndarray  # (H, W) f4 metric z-depth, metres; far plane where nothing is hit
    geom: np.ndarray  # (H, W) i4 geom id per pixel, -1 for background
    rgb: np.ndarray | None = None


class ViewRenderer:
    """Offscreen depth + segmentation (+ RGB) of one compiled scene at the ``view`` camera."""

    def __init__(self, model, camera: CameraConfig, rgb: bool = False):
        import mujoco

        from pipeline.sim import names

        self.mujoco = mujoco
        self.model = model
        self.data = mujoco.MjData(model)
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, names.CAMERA)
        try:
            self.renderer = mujoco.Renderer(model, camera.height, camera.width)
        except Exception as err:  # GL context or framebuffer too small
            raise MvpError(
                f"camera.width x camera.height = {camera.width}x{camera.height}: the GL context "
                f"cannot render at this size ({err}); lower the resolution"
            ) from None
        self.rgb = rgb
        mujoco.mj_forward(model, self.data)

    def close(self) -> None:
        self.renderer.close()

    def set_camera(self, pose7: np.ndarray) -> None:
        """Place the camera at an OpenCV pose (position + w-x-y-z, world)."""
        from pipeline.geometry import cv_to_mujoco_quat

        self.model.cam_pos[self.cam_id] = pose7[:3]
        self.model.cam_quat[self.cam_id] = cv_to_mujoco_quat(pose7[3:])
        self.mujoco.mj_kinematics(self.model, self.data)
        self.mujoco.mj_camlight(self.model, self.data)

    def render(self, pose7: np.ndarray) -> Observation:
        mj = self.mujoco
        self.set_camera(pose7)
        r = self.renderer
        r.update_scene(self.data, camera=self.cam_id)
        r.enable_depth_rendering()
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        geom = np.where(seg[..., 1] == int(mj.mjtObj.mjOBJ_GEOM), seg[..., 0], -1).astype(np.int32)
        rgb = r.render().copy() if self.rgb else None
        return Observation(depth=depth, geom=geom, rgb=rgb)


def fixed_rows(points: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """(M, 3) -> (n, 3) padded with zeros, or a random subset of n rows (order kept)."""
    out = np.zeros((n, 3), dtype=np.float32)
    m = len(points)
    if m > n:
        keep = np.sort(rng.choice(m, size=n, replace=False))
        points, m = points[keep], n
    out[:m] = points
    return out, m


def split_observation(
    obs: Observation,
    K: Intrinsics,
    object_geoms: np.ndarray,
    centre_cam: np.ndarray,
    cfg: RenderConfig,
    far: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object cloud, scene cloud (both camera frame, unpadded) and the object mask."""
    mask = np.isin(obs.geom, object_geoms)
    hit = (obs.geom >= 0) & (obs.depth < far * 0.999)
    obj = backproject(obs.depth, K, mask)
    scene = backproject(obs.depth, K, hit & ~mask)
    near = np.linalg.norm(scene - centre_cam, axis=1) <= cfg.scene_radius_m
    return obj, voxelise(scene[near], cfg.scene_voxel_m), mask


def canonical_pose(obj: CatalogObject, scene: SceneConfig, camera: CameraConfig) -> np.ndarray:
    """The object's resting pose (7,) in the compartment: dropped in its most upright stable
    orientation (:func:`pipeline.sim.catalog.stable_rest`) and settled in physics (deterministic), then placed at the nominal spot with the settled
    orientation.  Render, samples and evaluate all start from this pose."""
    import mujoco

    from pipeline.geometry import canonical_quat
    from pipeline.sim.layout import Layout
    from pipeline.sim.scene import Placement, build_spec, rest_height

    lay = Layout.from_config(scene)
    q0 = obj.rest_quat
    x, y = lay.object_xy()
    pos = np.array([x, y, lay.table_z + rest_height(obj, q0) + 0.002])
    model = build_spec(scene, camera, [Placement(obj, pos, q0)]).compile()
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=750)  # 1.5 s
    q = canonical_quat(data.qpos[3:7] / np.linalg.norm(data.qpos[3:7]))
    # snap to the nominal spot, keeping the settled tilt and yaw
    q = np.round(q, 6)
    q = q / np.linalg.norm(q)
    z = lay.table_z + rest_height(obj, q)
    return np.concatenate([[x, y, z], q])


def render_object(obj: CatalogObject, params: Params) -> dict[str, Any]:
    """All candidate views of one object: arrays per ``pipeline.dataset.schema`` + attrs."""
    from pipeline.geometry import quat_to_matrix
    from pipeline.sim.layout import Layout
    from pipeline.sim.scene import Placement, build_spec, object_geom_ids
    from pipeline.views import camera_poses, sample_positions

    cfg = params.render
    pose = canonical_pose(obj, params.scene, params.camera)
    lay = Layout.from_config(params.scene)
    rng = item_rng(params.seed, "render", obj.object_id)
    positions = sample_positions(cfg.n_views, pose[:3], params.views, lay, rng)
    poses = camera_poses(positions, pose[:3])
    model = build_spec(params.scene, params.camera, [Placement(obj, pose[:3], pose[3:])]).compile()
    K = Intrinsics.from_config(params.camera)
    geoms = object_geom_ids(model, 0)
    n = len(poses)
    obj_pts = np.zeros((n, cfg.n_points, 3), np.float32)
    obj_cnt = np.zeros(n, np.int32)
    scn_pts = np.zeros((n, cfg.scene_points, 3), np.float32)
    scn_cnt = np.zeros(n, np.int32)
    masks = np.zeros((n, K.height, K.width), np.uint8) if cfg.save_masks else None
    vr = ViewRenderer(model, params.camera)
    try:
        for k in range(n):
            R = quat_to_matrix(poses[k, 3:])
            centre_cam = R.T @ (pose[:3] - poses[k, :3])
            obs = vr.render(poses[k])
            o, s, m = split_observation(obs, K, geoms, centre_cam, cfg, params.camera.far_m)
            obj_pts[k], obj_cnt[k] = fixed_rows(o, cfg.n_points, rng)
            scn_pts[k], scn_cnt[k] = fixed_rows(s, cfg.scene_points, rng)
            if masks is not None:
                masks[k] = m
    finally:
        vr.close()
    arrays = {
        "cam_pose": poses,
        "obj_points": obj_pts,
        "obj_count": obj_cnt,
        "scene_points": scn_pts,
        "scene_count": scn_cnt,
    }
    if masks is not None:
        arrays["mask"] = masks
    attrs = {
        "object_id": obj.object_id,
        "name": obj.name,
        "group": obj.group,
        "mesh": obj.mesh_rel,
        "scale": obj.scale,
        "obj_pose": [float(v) for v in pose],
        "intrinsics": K.as_dict(),
        "table_z": float(lay.table_z),
        "extent": [float(v) for v in obj.extent],
        "mass_kg": obj.mass_kg,
    }
    return {"arrays": arrays, "attrs": attrs}


def write_views(out: Path, results: list[dict[str, Any]]) -> None:
    """Write per-object results into a Zarr v3 group at ``out`` (an atomic temp dir)."""
    import zarr

    root = zarr.open_group(str(out), mode="w", zarr_format=3)
    root.attrs["objects"] = [r["attrs"]["object_id"] for r in results]
    for r in results:
        g = root.create_group(r["attrs"]["object_id"])
        g.attrs.update(r["attrs"])
        for name, arr in r["arrays"].items():
            chunks = (min(64, arr.shape[0]),) + arr.shape[1:] if arr.ndim > 1 else arr.shape
            z = g.create_array(name, shape=arr.shape, dtype=arr.dtype, chunks=chunks)
            z[...] = arr


def _render_task(args: tuple[CatalogObject, Params]) -> dict[str, Any]:
    obj, params = args
    return render_object(obj, params)


def render_all(
    params: Params, out: Path, compute: ComputeConfig, repo_root: Path | str = "."
) -> list[str]:
    """Render every catalog object into ``out`` (``data/views/``); returns the object ids."""
    from pipeline.io import atomic_dir
    from pipeline.parallel import map_items
    from pipeline.sim.catalog import build_catalog

    catalog = build_catalog(params.objects, repo_root)
    # fail fast on bad geometry/camera before starting workers: one object, one view
    check = params.model_copy(update={"render": params.render.model_copy(update={"n_views": 1})})
    render_object(catalog[0], check)
    results = map_items(_render_task, [(o, params) for o in catalog], compute, desc="render")
    with atomic_dir(out) as tmp:
        write_views(tmp, results)
    return [o.object_id for o in catalog]
