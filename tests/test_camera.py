"""Intrinsics and back-projection against analytic geometry (rendered at 640x360)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pipeline.config import CameraConfig
from pipeline.geometry import look_at, matrix_to_quat
from pipeline.render import ViewRenderer
from pipeline.sim.camera import Intrinsics, backproject, project

CAM = CameraConfig(width=640, height=360, fovy_deg=42.0)


def _scene(geom: str) -> mujoco.MjModel:
    xml = f"""<mujoco><visual><global offwidth="640" offheight="360"/>
    <map znear="0.01" zfar="10"/></visual><statistic extent="1"/>
    <worldbody><light pos="0 0 2"/>{geom}<camera name="view" fovy="42"/></worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def _pose(eye, target) -> np.ndarray:
    return np.concatenate([eye, matrix_to_quat(look_at(np.array(eye), np.array(target)))])


def test_intrinsics_from_fov():
    K = Intrinsics.from_config(CAM)
    assert K.fy == pytest.approx(180 / np.tan(np.radians(21)))
    assert (K.cx, K.cy) == (319.5, 179.5)
    uv, z = project(np.array([[0.0, 0.0, 1.0]]), K)
    np.testing.assert_allclose(uv[0], [K.cx, K.cy])


def test_plane_at_known_distance():
    """A wall 0.5 m in front: every back-projected point lies on it within 1 mm."""
    model = _scene('<geom type="box" size="2 0.01 2" pos="0 0.51 0"/>')
    vr = ViewRenderer(model, CAM)
    obs = vr.render(_pose([0.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    vr.close()
    pts = backproject(obs.depth, Intrinsics.from_config(CAM), obs.geom >= 0)
    assert len(pts) == 640 * 360
    assert np.abs(pts[:, 2] - 0.5).max() < 1e-3


def test_box_edges_back_project_exactly():
    """A 10 cm cube face-on at 0.5 m: its x/y extent from the cloud matches within 1 mm."""
    model = _scene('<geom type="box" size="0.05 0.05 0.05" pos="0 0.55 0"/>')
    vr = ViewRenderer(model, CAM)
    obs = vr.render(_pose([0.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    vr.close()
    K = Intrinsics.from_config(CAM)
    pts = backproject(obs.depth, K, obs.geom >= 0)
    assert np.abs(pts[:, 2] - 0.5).max() < 1e-3
    # the outermost pixel centres sit within one pixel footprint (0.5 m / fx) of the true edge
    px = 0.5 / K.fx
    for axis in (0, 1):
        assert 0.05 - px - 1e-3 < pts[:, axis].max() <= 0.05 + 1e-3
        assert -0.05 - 1e-3 <= pts[:, axis].min() < -0.05 + px + 1e-3
    # image y points down: a point above the centre (world +z) has negative camera y
    top = pts[np.argmin(pts[:, 1])]
    assert top[1] < 0


def test_render_rows_are_top_down():
    """Row 0 of the depth image is the top of the view: a box above the axis appears there."""
    model = _scene('<geom type="box" size="0.05 0.01 0.05" pos="0 0.5 0.1"/>')
    vr = ViewRenderer(model, CAM)
    obs = vr.render(_pose([0.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    vr.close()
    rows = np.nonzero((obs.geom >= 0).any(axis=1))[0]
    assert rows.max() < 180


def test_one_pass_matches_mujoco_renderer():
    """Depth and segmentation from the single ID pass equal mujoco.Renderer's two passes."""
    model = _scene(
        '<geom type="box" size="2 0.01 2" pos="0 0.8 0"/>'
        '<geom type="sphere" size="0.1" pos="0.05 0.5 0"/>'
    )
    pose = _pose([0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    vr = ViewRenderer(model, CAM)
    obs = vr.render(pose)
    vr.close()
    r = mujoco.Renderer(model, CAM.height, CAM.width)
    data = mujoco.MjData(model)
    from pipeline.geometry import cv_to_mujoco_quat

    model.cam_pos[0], model.cam_quat[0] = pose[:3], cv_to_mujoco_quat(pose[3:])
    mujoco.mj_forward(model, data)
    r.update_scene(data, camera=0)
    r.enable_depth_rendering()
    depth = r.render().copy()
    r.disable_depth_rendering()
    r.enable_segmentation_rendering()
    seg = r.render().copy()
    r.close()
    np.testing.assert_allclose(obs.depth, depth, rtol=1e-6)
    geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
    np.testing.assert_array_equal(obs.geom, geom)
    assert {0, 1} <= set(np.unique(obs.geom))


def test_batched_split_matches_full_resolution():
    """The render stage's batched split: the object cloud is every object pixel; the strided
    scene cloud is voxelise()'d points of the full cloud's cells, and misses few of them."""
    from pipeline.config import RenderConfig
    from pipeline.geometry import voxelise
    from pipeline.render import split_observations

    model = _scene(
        '<geom type="box" size="2 0.01 2" pos="0 0.7 0"/>'
        '<geom type="box" size="2 2 0.01" pos="0 0 -0.12"/>'
        '<geom type="box" size="0.03 0.03 0.06" pos="0 0.45 -0.05"/>'
    )
    K = Intrinsics.from_config(CAM)
    cfg = RenderConfig(scene_radius_m=0.3, scene_voxel_m=0.01)
    poses = [_pose([x, 0.0, 0.05], [0.0, 0.45, -0.05]) for x in (-0.1, 0.0, 0.15)]
    vr = ViewRenderer(model, CAM)
    obs = [vr.render(p) for p in poses]
    vr.close()
    from pipeline.geometry import quat_to_matrix

    centres = np.array(
        [quat_to_matrix(p[3:]).T @ (np.array([0.0, 0.45, -0.05]) - p[:3]) for p in poses]
    )
    depth = np.stack([o.depth for o in obs])
    geom = np.stack([o.geom for o in obs])
    objs, scenes, masks = split_observations(depth, geom, K, np.array([2]), centres, cfg, 10.0)
    for j, o in enumerate(obs):
        np.testing.assert_array_equal(masks[j], o.geom == 2)
        np.testing.assert_allclose(objs[j], backproject(o.depth, K, o.geom == 2), atol=1e-6)
        full = backproject(o.depth, K, (o.geom >= 0) & (o.geom != 2))
        full = full[np.linalg.norm(full - centres[j], axis=1) <= cfg.scene_radius_m]
        ref = {tuple(c) for c in np.floor(voxelise(full, 0.01) / 0.01).astype(int)}
        got = [tuple(c) for c in np.floor(scenes[j] / np.float32(0.01)).astype(int)]
        assert len(got) == len(set(got))  # one point per cell
        # float32 vs float64 back-projection may move a boundary point to the next cell
        assert len(set(got) - ref) <= 0.01 * len(got), (len(set(got) - ref), len(got))
        assert len(set(got) & ref) >= 0.8 * len(ref), (len(got), len(ref))


def test_backproject_one_definition_for_every_caller():
    """Intrinsics or an (fx, fy, cx, cy) tuple give the same points; bad pixels are skipped;
    dtype is the caller's (float32 clouds, float64 for the TSDF) from the same float64 maths."""
    from pipeline.errors import MvpError

    K = Intrinsics.from_config(CameraConfig(width=64, height=48, fovy_deg=42.0))
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.2, 1.5, (48, 64)).astype(np.float32)
    depth[0, 0], depth[0, 1], depth[1, 0] = 0.0, np.inf, np.nan
    mask = rng.random((48, 64)) < 0.5
    mask[:2, :2] = True
    p32 = backproject(depth, K, mask)
    p64 = backproject(depth, (K.fx, K.fy, K.cx, K.cy), mask, dtype=np.float64)
    assert p32.dtype == np.float32 and p64.dtype == np.float64
    assert len(p32) == (mask & (depth > 0) & np.isfinite(depth)).sum()
    assert np.array_equal(p32, p64.astype(np.float32))
    v, u = np.nonzero(mask & (depth > 0) & np.isfinite(depth))  # row-major pixel order
    z = depth[v, u].astype(np.float64)
    assert np.array_equal(p64, np.stack([(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z], -1))
    uv, _ = project(p64, K)
    np.testing.assert_allclose(uv, np.stack([u, v], -1), atol=1e-9)
    assert len(backproject(depth, K)) == depth.size - 3  # no mask: every valid pixel
    with pytest.raises(MvpError, match="differ in size"):
        backproject(depth, K, mask[:10])
    with pytest.raises(MvpError, match="positive focal"):
        backproject(depth, (0.0, 1.0, 2.0, 3.0), mask)


def test_table_plane_in_camera_frame():
    """geometry.table_plane: world points on z = table_z satisfy n.p + d = 0 in the camera frame,
    points above it are on the normal's side, and n is world up seen from the camera."""
    from pipeline.geometry import quat_to_matrix, table_plane

    cam = _pose([0.3, -0.4, 0.5], [0.0, 0.0, 0.1])
    n, d = table_plane(cam, 0.1)
    R = quat_to_matrix(cam[3:])
    to_cam = lambda w: (np.asarray(w) - cam[:3]) @ R  # noqa: E731  (R.T @ (w - t), row-wise)
    on = to_cam([[0.0, 0.0, 0.1], [0.2, -0.1, 0.1], [-0.3, 0.5, 0.1]])
    np.testing.assert_allclose(on @ n + d, 0.0, atol=1e-12)
    assert to_cam([0.0, 0.0, 0.2]) @ n + d == pytest.approx(0.1)
    np.testing.assert_allclose(R @ n, [0.0, 0.0, 1.0], atol=1e-12)
