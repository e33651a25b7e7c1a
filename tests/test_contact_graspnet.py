"""Contact-GraspNet behind mvp's detector interface (the optional `cgn` extra).

The frame conversion is checked without the network, against the Panda finger geometry the
package ships.  The rest runs the network: on a machine without the extra these tests skip,
except under ``MVP_REQUIRE_CGN=1`` (``make test`` sets it, so CI exercises them and a broken
install fails instead of skipping).
"""

from __future__ import annotations

import os
import time
import warnings

import numpy as np
import pytest

from pipeline.errors import MvpError
from pipeline.geometry import matrix_to_quat
from pipeline.grasps import contact_graspnet as C
from pipeline.grasps import gripper
from tests.test_tsdf_detector import BOX_CENTRE, BOX_HALF, intrinsics, render_box, to_world

REQUIRED = os.environ.get("MVP_REQUIRE_CGN") == "1"
needs_cgn = pytest.mark.skipif(
    not REQUIRED and not C.available(),
    reason="the optional cgn extra is not installed (`make setup-cgn`)",
)


def cgn_pose(contact: np.ndarray, x: np.ndarray, z: np.ndarray, w: float) -> np.ndarray:
    """A hand-base pose built the way Contact-GraspNet's build_6d_grasps builds it."""
    T = np.eye(4)
    T[:3, 0], T[:3, 2] = x, z
    T[:3, 1] = np.cross(z, x)
    T[:3, 3] = contact - C.TCP_DEPTH_M * z + (w / 2) * x
    return T


def test_frame_conversion_matches_the_panda_finger_geometry():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    x, z = q[:, 0], q[:, 2]
    contact, w = np.array([0.05, -0.02, 0.45]), 0.046
    g = C.from_cgn(cgn_pose(contact, x, z, w)[None], np.array([w]), np.array([0.8]))
    T = g.poses[0]
    np.testing.assert_allclose(T[:3, 0], x)  # closing axis kept
    np.testing.assert_allclose(T[:3, 2], z)  # approach axis kept
    # finger A (origin - w/2 x) sits on the network's contact point, finger B across the opening
    np.testing.assert_allclose(T[:3, 3] - (w / 2) * T[:3, 0], contact, atol=1e-12)
    # the package's own Panda geometry: pad centres at z = 0.1034 m from the hand base, +-x
    yaml = pytest.importorskip("yaml")
    try:
        from importlib.resources import files

        coords = yaml.safe_load(
            files("cgn_pytorch")
            .joinpath("gripper/control_points/panda_gripper_coords.yaml")
            .read_text()
        )
    except ModuleNotFoundError:
        if REQUIRED:
            raise
        return
    left, right = (np.array(coords[f"gripper_{s}_center_flat"]) for s in ("left", "right"))
    assert left[2] == right[2] == pytest.approx(C.TCP_DEPTH_M)
    base = np.eye(4)
    g = C.from_cgn(base[None], np.array([left[0] - right[0]]), np.array([1.0]))
    o, half = g.poses[0][:3, 3], g.widths[0] / 2
    np.testing.assert_allclose(o - half * np.array([1.0, 0, 0]), right, atol=1e-9)
    np.testing.assert_allclose(o + half * np.array([1.0, 0, 0]), left, atol=1e-9)
    # mvp's pads (FINGER_DEPTH long about the origin) reach the Panda fingertip at 0.1122 m
    tip = np.array(coords["gripper_left_tip_flat"])[2]
    assert o[2] + gripper.FINGER_DEPTH_M / 2 >= tip


def test_widths_are_clipped_to_the_stroke():
    g = C.from_cgn(np.eye(4)[None].repeat(2, 0), np.array([-0.01, 0.2]), np.array([1.2, -0.1]))
    assert g.widths.tolist() == [0.0, gripper.MAX_OPENING_M]
    assert g.scores.tolist() == [1.0, 0.0]


def box_view(az: float, el: float, yaw: float = 0.0):
    """The ray-cast box of the TSDF tests with its camera pose: (depth, mask, pose, table, R, eye)."""
    depth, mask, _, table, R, eye = render_box(az, el, yaw=yaw)
    return depth, mask, np.r_[eye, matrix_to_quat(R)], table, R, eye


def test_bad_inputs_raise_clear_errors():
    rng = np.random.default_rng(0)
    pts = np.full((50, 3), 0.5)
    pose = np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    with pytest.raises(MvpError, match="NaN"):
        bad = pts.copy()
        bad[3, 1] = np.nan
        C.detect_cloud(bad, np.ones(50, bool), pose, rng)
    with pytest.raises(MvpError, match=r"\(N, 3\)"):
        C.detect_cloud(pts[:, :2], np.ones(50, bool), pose, rng)
    with pytest.raises(MvpError, match="obj_mask"):
        C.detect_cloud(pts, np.ones(50, np.uint8), pose, rng)
    with pytest.raises(MvpError, match="z <= 0"):
        C.detect_cloud(-pts, np.ones(50, bool), pose, rng)
    with pytest.raises(MvpError, match="cam_pose"):
        C.detect_cloud(pts, np.ones(50, bool), pose[:3], rng)
    depth, mask, *_ = render_box(0.0, 20.0)
    with pytest.raises(MvpError, match="mask"):
        C.detect_depth(depth, mask.astype(np.uint8), intrinsics(), pose, rng)
    with pytest.raises(MvpError, match="intrinsics"):
        C.detect_depth(depth, mask, (0.0, 1.0, 2.0, 3.0), pose, rng)
    # no target points: nothing to grasp (as the other detectors), before the network loads
    g = C.detect_cloud(np.zeros((0, 3)), np.zeros(0, bool), pose, rng)
    assert len(g) == 0 and g.poses.shape == (0, 4, 4)
    g = C.detect_cloud(pts, np.zeros(50, bool), pose, rng)
    assert len(g) == 0


def test_fit_to_cloud_centres_on_the_object_side_of_the_contact():
    # a 5 cm wide slab of points along x in [0, 0.05]; contact on its left face (x = 0)
    g = np.mgrid[0:0.0501:0.005, -0.01:0.0101:0.005, -0.02:0.0201:0.005].reshape(3, -1).T
    contact = np.array([[0.0, 0.0, 0.0]])
    for sign in (1.0, -1.0):  # the network's closing axis may point either way
        T = np.eye(4)[None].copy()
        T[0, :3, 0] = [sign, 0.0, 0.0]
        T[0, :3, 1] = [0.0, sign, 0.0]
        centres, axis, opening = C.fit_to_cloud(contact, T, g)
        np.testing.assert_allclose(axis[0], [1.0, 0.0, 0.0])  # into the object
        np.testing.assert_allclose(centres[0], [0.025, 0.0, 0.0], atol=1e-9)
        assert opening[0] == pytest.approx(0.05 + 2 * C.CLEARANCE_M)


def test_missing_extra_names_the_install_command(monkeypatch):
    from pipeline.quality import get_quality

    def missing():
        raise MvpError(f"{C.INSTALL_HINT}; import failed: No module named 'cgn_pytorch'")

    monkeypatch.setattr(C, "_modules", missing)
    with pytest.raises(MvpError, match="make setup-cgn"):
        get_quality("contact_graspnet")
    assert not C.available()


@needs_cgn
def test_rendered_box_top_grasp_lifts_it_in_physics():
    from pipeline.config import EvaluateConfig
    from pipeline.grasps import physics
    from tests.test_physics import make_scene

    depth, mask, pose, table, R, eye = box_view(0.0, 30.0)
    g = C.detect_depth(depth, mask, intrinsics(), pose, np.random.default_rng(0), table)
    assert len(g) >= 5
    assert np.all(np.diff(g.scores) <= 0) and 0 <= g.scores.min() <= g.scores.max() <= 1
    assert g.poses.shape == (len(g), 4, 4) and g.widths.shape == (len(g),)
    best = to_world(g.poses[0], R, eye)
    np.testing.assert_allclose(best[:3, :3].T @ best[:3, :3], np.eye(3), atol=1e-5)
    # on the box: over its footprint, the pads reaching below its top
    off = best[:3, 3] - BOX_CENTRE
    assert abs(off[0]) <= BOX_HALF[0] and abs(off[1]) <= BOX_HALF[1], off
    assert -BOX_HALF[2] <= off[2] <= BOX_HALF[2] + gripper.FINGER_DEPTH_M / 2, off
    assert best[2, 2] < -0.5  # from above, not up through the table
    assert 0.05 < g.widths[0] <= gripper.MAX_OPENING_M
    model, data = make_scene()  # the same 5 x 10 x 5 cm box on the same table
    r = physics.execute_grasp(model, data, best, g.widths[0], EvaluateConfig(), "obj_0")
    assert r.success, r


@needs_cgn
def test_top_grasps_lift_the_box_from_most_views():
    """The detector end to end on 12 views (6 directions x 2 box yaws): physics on its top 3."""
    from pipeline.config import EvaluateConfig
    from pipeline.grasps import physics
    from tests.test_physics import make_scene

    lifted = []
    for az, el in ((0, 30), (30, 45), (-20, 20), (0, 10), (45, 30), (-40, 40)):
        for k in (0, 1):
            depth, mask, pose, table, R, eye = box_view(az, el, yaw=0.3 * k)
            g = C.detect_depth(depth, mask, intrinsics(), pose, np.random.default_rng(k), table)
            for i in range(min(3, len(g))):
                model, data = make_scene(yaw=0.3 * k)
                T = to_world(g.poses[i], R, eye)
                r = physics.execute_grasp(model, data, T, g.widths[i], EvaluateConfig(), "obj_0")
                lifted.append(r.success)
    # measured 27 of 36 (the 10 deg views see no top face and fail); camera-frame input: 1
    assert len(lifted) == 36 and sum(lifted) >= 22, sum(lifted)


@needs_cgn
def test_deterministic_for_a_seed():
    depth, mask, pose, table, *_ = box_view(20.0, 30.0)
    a = C.detect_depth(depth, mask, intrinsics(), pose, np.random.default_rng(4), table)
    t = time.perf_counter()
    b = C.detect_depth(depth, mask, intrinsics(), pose, np.random.default_rng(4), table)
    dt = time.perf_counter() - t
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.scores, b.scores)
    np.testing.assert_array_equal(a.widths, b.widths)
    c = C.detect_depth(depth, mask, intrinsics(), pose, np.random.default_rng(5), table)
    assert not np.array_equal(a.scores, c.scores)  # the seed drives the sampling
    assert dt < 10.0


@needs_cgn
def test_quality_function_scores_views_in_unit_range():
    from pipeline.config import ScoringConfig
    from pipeline.quality import StoredView, get_quality

    fn = get_quality("contact_graspnet")
    cfg = ScoringConfig(quality="contact_graspnet", repeats=2)
    from pipeline.sim.camera import backproject

    attrs = {"table_z": BOX_CENTRE[2] - 0.025}
    for el in (20.0, 40.0):
        depth, mask, sp, _, R, eye = render_box(0.0, el)
        obj = backproject(depth, intrinsics(), mask)
        pose = np.r_[eye, matrix_to_quat(R)]
        view = StoredView("box", 0, obj, sp.astype(np.float32), pose, attrs)
        s = fn(view, np.random.default_rng(0), cfg)
        assert s.shape == (2,) and np.all((s >= 0) & (s <= 1)) and s.max() > 0.1, s
        np.testing.assert_array_equal(s, fn(view, np.random.default_rng(0), cfg))
    empty = StoredView("box", 1, np.zeros((0, 3), np.float32), sp, pose, attrs)
    assert fn(empty, np.random.default_rng(0), cfg).tolist() == [0.0, 0.0]


def _fps_clouds():
    """Clouds for the sampler: a blob, a regular grid (many equal distances), integer-valued
    points (duplicates), one smaller than N_CONTACTS (ratio 1) and a rendered scene."""
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.arange(40), np.arange(40), np.arange(8)), -1).reshape(-1, 3)
    depth, _, _, _, _, _ = box_view(20.0, 30.0)
    from pipeline.sim.camera import backproject

    yield (rng.normal(size=(15_000, 3)) * 0.1).astype(np.float32)
    yield (grid * 0.005).astype(np.float32)
    yield (rng.integers(0, 25, size=(6_000, 3)) * 0.01).astype(np.float32)
    yield (rng.normal(size=(1_500, 3)) * 0.05).astype(np.float32)
    yield backproject(depth, intrinsics(), depth > 0).astype(np.float32)


@needs_cgn
def test_contact_sample_is_torch_clusters_fps():
    """The numba sampler gives torch-cluster's indices, start included, and draws rand() once."""
    import torch
    from torch_geometric.nn import fps

    libc = C._libc()
    for seed, pts in enumerate(_fps_clouds()):
        libc.srand(seed)
        ratio = min(1.0, C.N_CONTACTS / len(pts))
        batch = torch.zeros(len(pts), dtype=torch.int64)
        ref = fps(torch.from_numpy(pts), batch, ratio=ratio, random_start=True).numpy()
        after_ref = libc.rand()
        libc.srand(seed)
        got = C.contact_sample(pts)
        assert libc.rand() == after_ref  # the network's own samplings see the same numbers
        np.testing.assert_array_equal(got, ref)


@needs_cgn
def test_build_6d_grasps_equals_the_packages_loop():
    import torch

    model = C.load_model()
    package = type(model).build_6d_grasps  # the unbound original, loop and all
    g = torch.Generator().manual_seed(0)
    for n in (1, 7, 2048):
        z1 = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=1)
        z2 = torch.randn(n, 3, generator=g)
        z2 = z2 - torch.sum(z1 * z2, dim=-1, keepdim=True) * z1  # as the network's forward
        z2 = z2 / torch.linalg.norm(z2, dim=1, keepdim=True)
        w = torch.rand(n, 1, generator=g) * 0.08
        c = torch.randn(n, 3, generator=g) * 0.2
        with warnings.catch_warnings():  # the package's torch.cross without dim=
            warnings.simplefilter("ignore", UserWarning)
            want = package(model, c, z1, z2, w, C.TCP_DEPTH_M)
        got = model.build_6d_grasps(c, z1, z2, w, C.TCP_DEPTH_M)
        assert torch.equal(got, want), (got - want).abs().max()


@needs_cgn
def test_large_buffers_are_reused_not_remapped():
    """After load_model, a 70 MB tensor allocated again comes from the heap: no fresh pages."""
    import resource

    import torch

    if getattr(C._libc(), "mallopt", None) is None:
        pytest.skip("not glibc")
    C.load_model()
    torch.ones(2048 * 64 * 128)  # allocated and freed once
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(3):
        torch.ones(2048 * 64 * 128)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    assert faults < 2_000, faults  # a fresh mapping each time: 3 x 16 384 pages
