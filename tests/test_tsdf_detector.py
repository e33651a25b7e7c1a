"""The TSDF detector on an analytically ray-cast box lying on a table (no GL needed)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from pipeline.errors import MvpError
from pipeline.geometry import look_at
from pipeline.grasps import gripper
from pipeline.grasps.tsdf_detector import (
    _box_corners,
    _swept_boxes,
    _swept_boxes_reference,
    detect_tsdf,
)

TABLE_TOP = 0.40
BOX_CENTRE = np.array([0.0, 0.0, TABLE_TOP + 0.025])
BOX_HALF = np.array([0.025, 0.05, 0.025])  # 5 x 10 x 5 cm, narrow side along world x
W, H, FOVY = 160, 120, np.deg2rad(42.0)


def intrinsics() -> tuple[float, float, float, float]:
    f = (H / 2) / np.tan(FOVY / 2)
    return (f, f, W / 2 - 0.5, H / 2 - 0.5)


def render_box(azimuth_deg: float, elevation_deg: float, dist: float = 0.45, yaw: float = 0.0):
    """Ray-cast the box and table: depth (H, W) f4, mask, scene points (camera), table, pose.

    Returns (depth, mask, scene_points (M, 3), table (normal, offset), R_wc (3, 3), eye (3,)).
    Azimuth 0 looks along world +y, as through the compartment's opening.
    """
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    eye = BOX_CENTRE + dist * np.array(
        [np.cos(el) * np.sin(az), -np.cos(el) * np.cos(az), np.sin(el)]
    )
    R = look_at(eye, BOX_CENTRE)  # world <- OpenCV camera
    fx, fy, cx, cy = intrinsics()
    v, u = np.mgrid[0:H, 0:W]
    d_cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, float)], -1).reshape(-1, 3)
    d_w = d_cam @ R.T  # (N, 3) per unit camera depth
    # box: slab test in the box frame (yawed about world z)
    c, s = np.cos(yaw), np.sin(yaw)
    Rb = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    o_b = Rb.T @ (eye - BOX_CENTRE)
    d_b = d_w @ Rb
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-BOX_HALF - o_b) / d_b
        t2 = (BOX_HALF - o_b) / d_b
    tnear = np.minimum(t1, t2).max(axis=1)
    tfar = np.maximum(t1, t2).min(axis=1)
    t_box = np.where((tnear <= tfar) & (tnear > 0), tnear, np.inf)
    with np.errstate(divide="ignore"):
        t_tab = (TABLE_TOP - eye[2]) / d_w[:, 2]
    hit_tab = t_tab > 0
    p_tab = eye + t_tab[:, None] * d_w
    hit_tab &= (np.abs(p_tab[:, :2]) < 0.4).all(axis=1)
    t_tab = np.where(hit_tab, t_tab, np.inf)
    depth = np.minimum(t_box, t_tab)
    mask = (t_box < t_tab).reshape(H, W)
    depth = np.where(np.isfinite(depth), depth, 0.0).reshape(H, W).astype(np.float32)
    table_px = (np.isfinite(t_tab) & (t_tab <= t_box)) & (
        np.linalg.norm(p_tab - BOX_CENTRE, axis=1) < 0.15
    )
    scene_points = d_cam[table_px] * t_tab[table_px, None]
    n_cam = R.T @ np.array([0.0, 0.0, 1.0])
    table = (n_cam, float(eye[2] - TABLE_TOP))
    return depth, mask, scene_points, table, R, eye


def to_world(pose_cam: np.ndarray, R: np.ndarray, eye: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, eye
    return T @ pose_cam


def hand_min_height(pose_world: np.ndarray, width: float) -> float:
    """Lowest world z of the hand boxes swept from pre-grasp to grasp."""
    c, h = _swept_boxes(np.array([width]))
    corners = _box_corners(c, h)[0] @ pose_world[:3, :3].T + pose_world[:3, 3]
    return float(corners[:, 2].min())


def detect(az: float, el: float, seed: int = 0, with_table: bool = True, with_scene: bool = True):
    depth, mask, sp, table, R, eye = render_box(az, el)
    sp = sp if with_scene else np.zeros((0, 3))
    g = detect_tsdf(
        depth, mask, intrinsics(), sp, np.random.default_rng(seed), table if with_table else None
    )
    return g, R, eye


def test_frontal_view_proposes_a_grasp_across_the_narrow_side():
    g, R, eye = detect(0.0, 20.0)
    assert len(g) > 0
    assert np.all(np.diff(g.scores) <= 0) and g.scores.min() >= 0 and g.scores.max() <= 1
    assert g.poses.shape == (len(g), 4, 4) and g.widths.shape == (len(g),)
    best = to_world(g.poses[0], R, eye)
    assert 0.05 <= g.widths[0] < gripper.MAX_OPENING_M
    assert abs(best[:3, 0] @ np.array([1.0, 0.0, 0.0])) > 0.9  # closes across the 5 cm side
    np.testing.assert_allclose(best[:3, :3].T @ best[:3, :3], np.eye(3), atol=1e-9)
    assert np.linalg.norm(best[:2, 3] - BOX_CENTRE[:2]) < 0.05


def test_top_grasp_lifts_the_box_in_physics():
    from pipeline.config import EvaluateConfig
    from pipeline.grasps import physics
    from tests.test_physics import make_scene

    g, R, eye = detect(0.0, 20.0)
    model, data = make_scene()  # the same box on the same table
    r = physics.execute_grasp(
        model, data, to_world(g.poses[0], R, eye), g.widths[0], EvaluateConfig(), "obj_0"
    )
    assert r.success, r


def test_below_table_grasps_rejected():
    # no scene points: only the table plane can stop hands reaching under the box
    free, R, eye = detect(0.0, 40.0, with_table=False, with_scene=False)
    lows = [
        hand_min_height(to_world(p, R, eye), w)
        for p, w in zip(free.poses, free.widths, strict=True)
    ]
    assert min(lows) < TABLE_TOP  # without the plane some hands reach below the table
    g, R, eye = detect(0.0, 40.0, with_scene=False)
    assert len(g) > 0
    lows = [hand_min_height(to_world(p, R, eye), w) for p, w in zip(g.poses, g.widths, strict=True)]
    assert min(lows) >= TABLE_TOP


def test_deterministic_for_a_seed_and_fast():
    a, _, _ = detect(20.0, 30.0, seed=4)
    t = time.perf_counter()
    b, _, _ = detect(20.0, 30.0, seed=4)
    assert time.perf_counter() - t < 2.0
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.scores, b.scores)


def test_empty_observation_gives_no_grasps():
    depth = np.full((H, W), 0.5, np.float32)
    g = detect_tsdf(
        depth, np.zeros((H, W), bool), intrinsics(), np.zeros((0, 3)), np.random.default_rng(0)
    )
    assert len(g) == 0 and g.poses.shape == (0, 4, 4)


def test_fused_voxels_sit_on_the_observed_surface():
    from pipeline.grasps.tsdf_detector import fuse_tsdf, occupied_voxels

    depth = np.full((H, W), 0.5, np.float32)  # a wall 0.5 m ahead, seen through a square mask
    mask = np.zeros((H, W), bool)
    mask[40:80, 60:100] = True
    from pipeline.sim.camera import backproject

    pts = backproject(depth, intrinsics(), mask, dtype=np.float64)
    tsdf, wgt, origin, vox = fuse_tsdf(depth, mask, intrinsics(), pts, 0.004, 0.012)
    occ = occupied_voxels(tsdf, wgt, origin, vox, 0.012)
    assert len(occ) > 0
    assert occ[:, 2].min() >= 0.5 - vox and occ[:, 2].max() <= 0.5 + 0.012 + vox
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    assert (occ[:, :2] >= lo[:2] - 2 * vox).all() and (occ[:, :2] <= hi[:2] + 2 * vox).all()


def test_box_test_matches_naive_reference():
    from pipeline.grasps.tsdf_detector import _inside_any, _inside_any_naive, _inside_any_numpy

    rng = np.random.default_rng(1)
    local = rng.uniform(-0.12, 0.12, (6, 40, 3)).astype(np.float32)
    c, h = _swept_boxes(rng.uniform(0.02, 0.08, 6))
    np.testing.assert_array_equal(_inside_any(local, c, h), _inside_any_naive(local, c, h))
    # points on the faces (strict <: outside), one float32 step inside, and more points than
    # one compiled chunk (collision.CHUNK), with the only hit in the last chunk
    on_face = np.broadcast_to((c[:, 2] + h[:, 2]).astype(np.float32)[:, None], (6, 150, 3))
    face = np.array(on_face)
    inward = np.nextafter(face, np.float32(0.0))
    inward[:3, :-1] = 9.0  # grasps 0-2: only the last point can hit
    for pts in (face, inward):
        got = _inside_any(pts, c, h)
        np.testing.assert_array_equal(got, _inside_any_naive(pts, c, h))
        np.testing.assert_array_equal(got, _inside_any_numpy(pts, c, h))
    assert not _inside_any(face, c, h).any()


def test_swept_boxes_equal_hand_boxes():
    """The vectorised boxes are hand_boxes' values to the last bit (clip included)."""
    widths = np.array([-0.01, 0.0, 1e-9, 0.013, 0.0375, 0.08, 0.2])
    c, h = _swept_boxes(widths)
    np.testing.assert_array_equal(c, _swept_boxes_reference(widths)[0])
    np.testing.assert_array_equal(h, _swept_boxes_reference(widths)[1])
    for g, w in enumerate(widths):
        for k, box in enumerate(gripper.hand_boxes(float(w))):
            sw = gripper.swept(box)
            assert tuple(c[g, k]) == sw.center and tuple(h[g, k]) == sw.half


@pytest.mark.parametrize("seed", range(5))
def test_candidate_frames_match_loop(seed):
    from pipeline.grasps.tsdf_detector import _candidate_frames, _candidate_frames_reference

    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(200, 3)) * rng.uniform(0.005, 0.06, 3) + rng.uniform(-0.2, 0.2, 3)
    centroid = pts.mean(axis=0)
    axes = np.linalg.svd(pts - centroid, full_matrices=False)[2].T
    extent = np.ptp((pts - centroid) @ axes, axis=0)
    got = _candidate_frames(centroid, axes, extent, np.random.default_rng(seed + 10))
    want = _candidate_frames_reference(centroid, axes, extent, np.random.default_rng(seed + 10))
    for a, b in zip(got, want, strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


def test_bad_inputs_raise():
    depth, mask, sp, table, _, _ = render_box(0.0, 20.0)
    rng = np.random.default_rng(0)
    with pytest.raises(MvpError, match="mask"):
        detect_tsdf(depth, mask.astype(np.uint8), intrinsics(), sp, rng)
    with pytest.raises(MvpError, match="intrinsics"):
        detect_tsdf(depth, mask, (0.0, 1.0, 2.0, 3.0), sp, rng)
    with pytest.raises(MvpError, match="scene_points"):
        detect_tsdf(depth, mask, intrinsics(), sp[:, :2], rng)
    with pytest.raises(MvpError, match="table"):
        detect_tsdf(depth, mask, intrinsics(), sp, rng, (np.array([0.0, 2.0, 0.0]), 0.1))
