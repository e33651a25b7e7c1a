"""Quality-function registry and the two built-ins."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import ScoringConfig
from pipeline.errors import MvpError
from pipeline.quality import QUALITY, StoredView, check_scores, get_quality
from pipeline.quality.grasp import grasp_quality, top_k_mean
from pipeline.quality.visible_surface import visible_surface_quality
from tests.test_antipodal import CENTRE, HALF, raycast_box, subsample, yaw

CFG = ScoringConfig(repeats=2, n_candidates=128)
INTR = {"fx": 450.0, "fy": 450.0, "cx": 0.0, "cy": 0.0, "width": 400, "height": 400}


def make_view(pts, mesh_root=None, table_z=None, obj_pose=(0, 0, 0.45, 1, 0, 0, 0)) -> StoredView:
    # camera frame = world frame (identity pose) so obj_pose is directly in the camera frame;
    # the principal point is the image centre shifted so the synthetic (u, v) = f X/Z + 200
    attrs = {
        "intrinsics": dict(INTR, cx=200.0, cy=200.0),
        "obj_pose": list(obj_pose),
        "mesh": "box.obj",
        "scale": 1.0,
    }
    if table_z is not None:
        attrs["table_z"] = table_z
    return StoredView(
        "obj",
        0,
        np.asarray(pts, np.float32),
        np.zeros((0, 3), np.float32),
        np.array([0, 0, 0, 1.0, 0, 0, 0]),
        attrs,
        mesh_root,
    )


def test_registry_resolves_builtins_and_dotted_path():
    assert set(QUALITY) >= {"grasp", "visible_surface"}
    assert get_quality("grasp") is grasp_quality
    assert get_quality("visible_surface") is visible_surface_quality
    assert get_quality("pipeline.quality.grasp:grasp_quality") is grasp_quality


@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("grsp", "registered.*grasp.*visible_surface"),
        ("no_such_mod:fn", "cannot import"),
        ("pipeline.quality.grasp:nope", "no function"),
    ],
)
def test_registry_errors(name, match):
    with pytest.raises(MvpError, match=match):
        get_quality(name)


def test_check_scores_rejects_bad_output():
    view = make_view(np.zeros((0, 3)))
    check_scores([0.1, 0.2], view, CFG)
    for bad, match in (([np.nan, 0.1], "NaN"), ([0.1], "shape"), ([0.5, 1.5], "outside")):
        with pytest.raises(MvpError, match=match):
            check_scores(bad, view, CFG)


def test_top_k_mean_pads_with_zeros():
    assert top_k_mean(np.array([0.5, 1.0]), 4) == pytest.approx(0.375)
    assert top_k_mean(np.arange(20) / 20, 10) == pytest.approx(np.mean(np.arange(10, 20) / 20))


def test_grasp_quality_empty_and_seen():
    empty = grasp_quality(make_view(np.zeros((0, 3))), np.random.default_rng(0), CFG)
    np.testing.assert_array_equal(empty, [0.0, 0.0])
    pts = subsample(raycast_box(HALF, yaw(20), CENTRE))
    s = grasp_quality(make_view(pts), np.random.default_rng(0), CFG)
    assert s.shape == (2,) and np.all((s > 0) & (s <= 1))


@pytest.fixture
def box_mesh(tmp_path):
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box(2 * HALF[0], 2 * HALF[1], 2 * HALF[2])
    o3d.io.write_triangle_mesh(str(tmp_path / "box.obj"), mesh)
    return tmp_path


def test_visible_surface_fraction(box_mesh):
    cfg = ScoringConfig(repeats=2, quality="visible_surface")
    area = {0: 4 * HALF[1] * HALF[2], 1: 4 * HALF[0] * HALF[2], 2: 4 * HALF[0] * HALF[1]}
    total = 2 * sum(area.values())
    front = visible_surface_quality(
        make_view(raycast_box(HALF, np.eye(3), CENTRE), box_mesh), np.random.default_rng(0), cfg
    )
    assert front.shape == (2,) and front[0] == front[1]
    # the depth tolerance also counts a few mm of the edge-on side faces as seen
    assert area[2] / total - 0.01 < front[0] < area[2] / total + 0.07
    q = np.array([np.cos(np.radians(10)), 0, np.sin(np.radians(10)), 0])  # yaw 20 deg about y
    side = visible_surface_quality(
        make_view(
            subsample(raycast_box(HALF, yaw(20), CENTRE)), box_mesh, obj_pose=(0, 0, 0.45, *q)
        ),
        np.random.default_rng(0),
        cfg,
    )
    assert side[0] == pytest.approx((area[2] + area[0]) / total, abs=0.07)
    assert side[0] > front[0] + 0.15
    empty = visible_surface_quality(make_view(np.zeros((0, 3)), box_mesh), None, cfg)
    np.testing.assert_array_equal(empty, [0.0, 0.0])


def test_visible_surface_needs_mesh(tmp_path):
    cfg = ScoringConfig(quality="visible_surface")
    pts = raycast_box(HALF, np.eye(3), CENTRE)
    with pytest.raises(MvpError, match="--mesh-root"):
        visible_surface_quality(make_view(pts), None, cfg)
    with pytest.raises(MvpError, match="not found"):
        visible_surface_quality(make_view(pts, tmp_path), None, cfg)


def test_view_table_plane_in_camera_frame():
    view = make_view(np.zeros((0, 3)), table_z=0.5)
    n, d = view.table_plane()
    np.testing.assert_allclose(n, [0, 0, 1])
    assert n @ np.array([0, 0, 0.5]) + d == pytest.approx(0.0)
