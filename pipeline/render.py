"""Candidate-view rendering (paper §III-A-1, stage ``render``).

For each catalog object, at its canonical resting pose inside the compartment, ``render.n_views``
admissible viewpoints look at the object centre with no roll; each is rendered (depth +
segmentation), the object's pixels are back-projected into a fixed-size object cloud, and the
non-object points near the object (table, walls) into a voxelised scene cloud, both in the camera
frame.  Objects are independent dask tasks; the parent writes the Zarr store atomically.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.clouds import CloudSplitter, decode_frame
from pipeline.config import CameraConfig, ComputeConfig, Params, RenderConfig, SceneConfig
from pipeline.dataset.schema import VIEW_YAW
from pipeline.errors import MvpError
from pipeline.geometry import voxelise
from pipeline.rng import Stream, item_rng
from pipeline.sim.camera import Intrinsics
from pipeline.sim.catalog import CatalogObject

os.environ.setdefault("MUJOCO_GL", "egl")


@dataclass
class RenderedFrame:
    """One rendered camera frame: images only, the whole scene (no object cloud yet)."""

    depth: np.ndarray  # (H, W) f4 metric z-depth, metres; far plane where nothing is hit
    geom: np.ndarray  # (H, W) i4 geom id per pixel, -1 for background
    rgb: np.ndarray | None = None


class ViewRenderer:
    """Offscreen depth + segmentation (+ RGB) of one compiled scene at the ``view`` camera.

    Depth and segmentation come from one pass: MuJoCo's segmentation pass (flat ID colours, no
    lighting) fills the depth buffer too, and one ``mjr_readPixels`` reads both, where
    ``mujoco.Renderer`` renders and synchronises twice (llvmpipe rasterises at the read).  The
    depth buffer is linearised exactly as ``mujoco.Renderer`` does (``tests/test_camera.py``
    checks it against analytic geometry).  RGB, when asked for, is a separate lit pass.
    """

    def __init__(self, model, camera: CameraConfig, rgb: bool = False):
        import mujoco

        from pipeline.sim import names

        self.mujoco = mujoco
        self.model = model
        self.data = mujoco.MjData(model)
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, names.CAMERA)
        self.width, self.height = camera.width, camera.height
        self._gl = self._ctx = None
        try:
            if camera.width > model.vis.global_.offwidth or (
                camera.height > model.vis.global_.offheight
            ):
                raise ValueError("camera larger than the model's offscreen buffer")
            self._gl = mujoco.GLContext(camera.width, camera.height)
            self._gl.make_current()
            self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
            self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
            self._rect = mujoco.MjrRect(0, 0, camera.width, camera.height)
            self._check_buffer()
        except Exception as err:  # GL context or framebuffer too small
            self.close()
            raise MvpError(
                f"camera.width x camera.height = {camera.width}x{camera.height}: the GL context "
                f"cannot render at this size ({err}); lower the resolution"
            ) from None
        self._scene = mujoco.MjvScene(model, maxgeom=max(1000, 2 * model.ngeom))
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self.cam_id
        extent = model.stat.extent
        near, far = model.vis.map.znear * extent, model.vis.map.zfar * extent
        # OpenGL depth in [0, 1] -> metric z (as mujoco.Renderer, in float64)
        self._c = -0.5 * (-(far + near) / (far - near)) - 0.5
        self._d = -0.5 * (-(2.0 * far * near) / (far - near))
        self._rgb_buf = np.empty((camera.height, camera.width, 3), np.uint8)
        self._depth_buf = np.empty((camera.height, camera.width), np.float32)
        self.rgb = rgb
        mujoco.mj_forward(model, self.data)

    def _check_buffer(self) -> None:
        """The offscreen framebuffer really holds width x height (MuJoCo clips silently)."""
        if self._ctx.offWidth < self.width or self._ctx.offHeight < self.height:
            raise ValueError(f"offscreen framebuffer is {self._ctx.offWidth}x{self._ctx.offHeight}")

    def close(self) -> None:
        if self._ctx is not None:
            if self._gl is not None:
                self._gl.make_current()
            self._ctx.free()
            self._ctx = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    def set_camera(self, pose7: np.ndarray) -> None:
        """Place the camera at an OpenCV pose (position + w-x-y-z, world)."""
        from pipeline.geometry import cv_to_mujoco_quat

        self.model.cam_pos[self.cam_id] = pose7[:3]
        self.model.cam_quat[self.cam_id] = cv_to_mujoco_quat(pose7[3:])
        self.mujoco.mj_kinematics(self.model, self.data)
        self.mujoco.mj_camlight(self.model, self.data)

    def render(self, pose7: np.ndarray) -> RenderedFrame:
        mj = self.mujoco
        self.set_camera(pose7)
        self._gl.make_current()
        scn = self._scene
        mj.mjv_updateScene(
            self.model, self.data, self._opt, None, self._cam, mj.mjtCatBit.mjCAT_ALL.value, scn
        )
        flags = scn.flags.copy()
        scn.flags[mj.mjtRndFlag.mjRND_SEGMENT] = True
        scn.flags[mj.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            mj.mjr_render(self._rect, scn, self._ctx)
            mj.mjr_readPixels(self._rgb_buf, self._depth_buf, self._rect, self._ctx)
        finally:
            np.copyto(scn.flags, flags)
        # segmentation colour -> segid + 1 (0 = background) -> geom id (-1 for non-geoms)
        lut = np.full(max(256, scn.ngeom + 2), -1, np.int32)  # beyond ngeom: -1
        for g in scn.geoms[: scn.ngeom]:
            if g.segid != -1 and g.objtype == int(mj.mjtObj.mjOBJ_GEOM):
                lut[g.segid + 1] = g.objid
        depth = np.empty((self.height, self.width), np.float32)
        geom = np.empty((self.height, self.width), np.int32)
        # ids fit the red channel (green and blue are 0) below 255 scene geoms
        decode_frame(
            self._depth_buf, self._rgb_buf, lut, scn.ngeom >= 255, self._c, self._d, depth, geom
        )
        rgb = None
        if self.rgb:
            mj.mjr_render(self._rect, scn, self._ctx)
            mj.mjr_readPixels(self._rgb_buf, None, self._rect, self._ctx)
            rgb = self._rgb_buf[::-1].copy()
        return RenderedFrame(depth=depth, geom=geom, rgb=rgb)


def fixed_rows(points: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """(M, 3) -> (n, 3) padded with zeros, or a random subset of n rows (order kept)."""
    out = np.zeros((n, 3), dtype=np.float32)
    m = len(points)
    if m > n:
        keep = np.sort(rng.choice(m, size=n, replace=False))
        points, m = points[keep], n
    out[:m] = points
    return out, m


def split_observations_reference(
    depth: np.ndarray,
    geom: np.ndarray,
    K: Intrinsics,
    object_geoms: np.ndarray,
    centres_cam: np.ndarray,
    cfg: RenderConfig,
    far: float,
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Object and scene clouds (camera frame, unpadded) and object masks of B views, in numpy:
    the specification of :func:`split_observations`, which computes the same bytes compiled.

    ``depth``, ``geom``: (B, H, W) as :class:`RenderedFrame`; ``centres_cam``: (B, 3) the object
    centre in each camera.  The object cloud holds every object pixel, in row-major pixel order.
    The scene cloud (non-object pixels within ``render.scene_radius_m`` of the centre) is
    voxelised at ``render.scene_voxel_m`` with :func:`pipeline.geometry.voxelise`, and
    back-projected from a pixel grid of
    stride ``s`` such that one voxel at the farthest scene depth of the view still spans ``2 s``
    pixels (two samples per voxel: surfaces seen at a grazing angle, like the side walls from
    a frontal view, keep most of their voxels -- ``tests/test_camera.py``; one sample per voxel
    lost 42 % of them).  At 320x180 that stride is 1; at 1280x720 about 4.
    """
    b = len(depth)
    geoms = np.asarray(object_geoms)
    mask = geom == geoms[0] if len(geoms) == 1 else np.isin(geom, geoms)
    c = np.asarray(centres_cam, dtype=np.float64).reshape(b, 3)

    def cloud(sel: np.ndarray, d: np.ndarray, s: int):
        # flatnonzero + divmod: ~8x faster than a 3-D np.nonzero
        i = np.flatnonzero(sel)
        h, w = sel.shape[1:]
        bi, rem = np.divmod(i, h * w)
        v, u = np.divmod(rem, w)
        z = d.ravel()[i].astype(np.float64)
        pts = np.stack([(u * s - K.cx) * (z / K.fx), (v * s - K.cy) * (z / K.fy), z], axis=-1)
        return bi, pts

    bi, pts = cloud(mask, depth, 1)
    cuts = np.cumsum(np.bincount(bi, minlength=b))[:-1]
    objs = np.split(pts.astype(np.float32), cuts)

    r, vox = cfg.scene_radius_m, cfg.scene_voxel_m
    scenes = []
    for j in range(b):
        # per view, in float32 and on the strided grid: few, small temporaries (allocation of
        # large ones dominated the cost)
        cx, cy, cz = (float(x) for x in c[j])
        s = stride(K, cz, cfg)
        d, g = depth[j, ::s, ::s], geom[j, ::s, ::s]
        # beyond cz + r is also nearer than the far plane (cz + r < far for admissible views)
        sel = np.abs(d - np.float32(cz)) <= np.float32(r)
        sel &= g >= 0
        sel &= g != geoms[0] if len(geoms) == 1 else ~np.isin(g, geoms)
        i = np.flatnonzero(sel)
        ru, rv = _pixel_offsets(K, sel.shape, s)  # u*s - cx, v*s - cy per grid cell
        z = d.ravel()[i]
        x = ru[i] * (z / np.float32(K.fx))
        y = rv[i] * (z / np.float32(K.fy))
        dx, dy, dz = x - cx, y - cy, z - cz
        near = np.flatnonzero(dx * dx + dy * dy + dz * dz <= r * r)
        pts = np.empty((len(near), 3), np.float32)
        pts[:, 0], pts[:, 1], pts[:, 2] = x[near], y[near], z[near]
        scenes.append(voxelise(pts, vox))
    return objs, scenes, mask


def stride(K: Intrinsics, centre_z: float, cfg: RenderConfig) -> int:
    """Scene-cloud pixel stride: one voxel at the farthest scene depth spans ``2 s`` pixels."""
    r, vox = cfg.scene_radius_m, cfg.scene_voxel_m
    return max(1, int(vox * min(K.fx, K.fy) / (2.0 * max(centre_z + r, 1e-3))))


_SPLITTERS = threading.local()  # buffers and voxel table per thread (dask workers may thread)


def split_observations(
    depth: np.ndarray,
    geom: np.ndarray,
    K: Intrinsics,
    object_geoms: np.ndarray,
    centres_cam: np.ndarray,
    cfg: RenderConfig,
    far: float,
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Object and scene clouds (camera frame, unpadded) and object masks of B views at once.

    Byte for byte :func:`split_observations_reference` (see there for what the clouds hold),
    in one compiled pass per view (:mod:`pipeline.clouds`); a view whose voxel box would exceed
    :data:`pipeline.clouds.CELLS_MAX` cells goes through the reference.
    """
    b = len(depth)
    c = np.asarray(centres_cam, dtype=np.float64).reshape(b, 3)
    objs, scenes, masks = [], [], np.empty(depth.shape, bool)
    for j in range(b):
        o, sc, masks[j] = _split_one(depth[j], geom[j], K, object_geoms, c[j], cfg, far)
        objs.append(o)
        scenes.append(sc)
    return objs, scenes, masks


def _split_one(depth, geom, K, object_geoms, centre, cfg, far):
    """One view of :func:`split_observations` (object cloud, scene cloud, mask)."""
    r, vox = cfg.scene_radius_m, cfg.scene_voxel_m
    splitter = getattr(_SPLITTERS, "splitter", None)
    if splitter is None:
        splitter = _SPLITTERS.splitter = CloudSplitter()
    out = splitter.split(depth, geom, object_geoms, K, centre, r, vox, stride(K, centre[2], cfg))
    if out is None:
        o, sc, m = split_observations_reference(
            depth[None], geom[None], K, object_geoms, np.asarray(centre)[None], cfg, far
        )
        out = (o[0], sc[0], m[0])
    return out


_OFFSETS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _pixel_offsets(K: Intrinsics, shape: tuple[int, int], s: int):
    """(u*s - cx, v*s - cy) for every cell of an (h, w) grid of stride ``s``, flattened, float64
    (as the int - float32 arithmetic they replace, so the clouds are bit-identical); cached."""
    key = (K.fx, K.fy, K.cx, K.cy, shape, s)
    offsets = _OFFSETS.get(key)
    if offsets is None:
        h, w = shape
        u = np.arange(w, dtype=np.int64) * s - np.float32(K.cx)
        v = np.arange(h, dtype=np.int64) * s - np.float32(K.cy)
        offsets = (np.tile(u, h), np.repeat(v, w))
        _OFFSETS.clear()
        _OFFSETS[key] = offsets
    return offsets


def split_observation(
    obs: RenderedFrame,
    K: Intrinsics,
    object_geoms: np.ndarray,
    centre_cam: np.ndarray,
    cfg: RenderConfig,
    far: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One view of :func:`split_observations`: object cloud, scene cloud and object mask."""
    centre = np.asarray(centre_cam, dtype=np.float64)
    return _split_one(obs.depth, obs.geom, K, object_geoms, centre, cfg, far)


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


def yaw_order(yaws_deg: list[float]) -> list[float]:
    """``render.yaws_deg`` in storage order: the one nearest the canonical pose first (its views
    keep the indices, score streams and optimum of a single-yaw render), the rest as given."""
    first = min(yaws_deg, key=abs)
    return [first, *(y for y in yaws_deg if y != first)]


def render_object(obj: CatalogObject, params: Params) -> dict[str, Any]:
    """All candidate views of one object: arrays per ``pipeline.dataset.schema`` + attrs.

    ``render.n_views`` views at each of ``render.yaws_deg`` (the object turned about world z
    from its canonical resting pose; the walls stay).  Yaw 0 draws from the object's render
    stream exactly as a single-yaw render does, every other yaw from its own sub-stream, so
    adding yaws leaves the canonical views byte-identical.  With more than one yaw the views
    are stored yaw after yaw (:func:`yaw_order`: the yaw nearest 0 first, so its views keep
    their indices and scores) with a ``view_yaw`` array (rad)."""
    from pipeline.geometry import quat_to_matrix, yawed
    from pipeline.sim.layout import Layout
    from pipeline.sim.scene import Placement, build_spec, object_geom_ids
    from pipeline.views import camera_poses, sample_positions

    cfg = params.render
    canon = canonical_pose(obj, params.scene, params.camera)
    lay = Layout.from_config(params.scene)
    K = Intrinsics.from_config(params.camera)
    parts: list[dict[str, np.ndarray]] = []
    for yaw_deg in yaw_order(cfg.yaws_deg):
        yaw = float(np.radians(yaw_deg))
        pose = yawed(canon, yaw)
        stream = () if yaw_deg == 0.0 else (f"yaw{yaw_deg:g}",)
        rng = item_rng(params.seed, Stream.RENDER, obj.object_id, *stream)
        positions = sample_positions(cfg.n_views, pose[:3], params.views, lay, rng)
        poses = camera_poses(positions, pose[:3])
        model = build_spec(
            params.scene, params.camera, [Placement(obj, pose[:3], pose[3:])]
        ).compile()
        geoms = object_geom_ids(model, 0)
        n = len(poses)
        obj_pts = np.zeros((n, cfg.n_points, 3), np.float32)
        obj_cnt = np.zeros(n, np.int32)
        scn_pts = np.zeros((n, cfg.scene_points, 3), np.float32)
        scn_cnt = np.zeros(n, np.int32)
        masks = np.zeros((n, K.height, K.width), np.uint8) if cfg.save_masks else None
        vr = ViewRenderer(model, params.camera)
        # the object centre in each camera frame
        R = quat_to_matrix(poses[:, 3:])
        try:
            for k in range(n):
                obs = vr.render(poses[k])
                centre = R[k].T @ (pose[:3] - poses[k, :3])
                o, sc, m = split_observation(obs, K, geoms, centre, cfg, params.camera.far_m)
                obj_pts[k], obj_cnt[k] = fixed_rows(o, cfg.n_points, rng)
                scn_pts[k], scn_cnt[k] = fixed_rows(sc, cfg.scene_points, rng)
                if masks is not None:
                    masks[k] = m
        finally:
            vr.close()
        part = {
            "cam_pose": poses,
            "obj_points": obj_pts,
            "obj_count": obj_cnt,
            "scene_points": scn_pts,
            "scene_count": scn_cnt,
        }
        if masks is not None:
            part["mask"] = masks
        if len(cfg.yaws_deg) > 1:
            part[VIEW_YAW] = np.full(n, yaw, np.float64)
        parts.append(part)
    arrays = {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
    attrs = {
        "object_id": obj.object_id,
        "name": obj.name,
        "group": obj.group,
        "mesh": obj.mesh_rel,
        "scale": obj.scale,
        "obj_pose": [float(v) for v in canon],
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
