"""Antipodal detector on synthetic single-view clouds (pixel ray-cast boxes, camera at origin)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.config import ScoringConfig
from pipeline.errors import MvpError
from pipeline.grasps import antipodal, collision, gripper

# The geometric terms (friction cone, support, far side, collisions) are tested with the
# centring term off, on boxes whose size isolates each term; centring has its own tests below.
CFG = ScoringConfig(n_candidates=256, repeats=1, com_sigma_m=0.0)
CENTRED = ScoringConfig(n_candidates=256, repeats=1)  # the default: centring on (3 cm)
CENTRE = np.array([0.0, 0.0, 0.45])
HALF = (0.02, 0.05, 0.05)  # 4 cm narrow along box x; 10 cm (too wide for the hand) otherwise


def yaw(deg: float) -> np.ndarray:
    """Rotation about the camera y axis (image vertical)."""
    return Rotation.from_euler("y", deg, degrees=True).as_matrix()


def raycast_box(half, R, c, f=450.0, extra_faces=(), spacing=0.002) -> np.ndarray:
    """(N, 3) f4 camera-frame points of a box (half extents, rotation R, centre c) seen by a
    pinhole at the origin (focal f px, one point per pixel); ``extra_faces`` (axis, sign) adds
    faces a single view cannot see, sampled on a grid."""
    half = np.asarray(half, float)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    corners = (signs * half) @ R.T + c
    uv = corners[:, :2] / corners[:, 2:3] * f
    u = np.arange(np.floor(uv[:, 0].min()) - 2, np.ceil(uv[:, 0].max()) + 2)
    v = np.arange(np.floor(uv[:, 1].min()) - 2, np.ceil(uv[:, 1].max()) + 2)
    U, V = np.meshgrid(u, v, indexing="ij")
    d = np.stack([U.ravel() / f, V.ravel() / f, np.ones(U.size)], 1)
    o, db = -(R.T @ c), d @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / db, (half - o) / db
    tmin = np.nanmax(np.minimum(t1, t2), 1)
    tmax = np.nanmin(np.maximum(t1, t2), 1)
    hit = (tmax >= tmin) & (tmin > 0)
    out = [d[hit] * tmin[hit, None]]
    for ax, sg in extra_faces:
        a, b = [i for i in range(3) if i != ax]
        A, B = np.meshgrid(
            np.arange(-half[a], half[a] + 1e-9, spacing),
            np.arange(-half[b], half[b] + 1e-9, spacing),
            indexing="ij",
        )
        loc = np.zeros((A.size, 3))
        loc[:, ax], loc[:, a], loc[:, b] = sg * half[ax], A.ravel(), B.ravel()
        out.append(loc @ R.T + c)
    return np.concatenate(out).astype(np.float32)


def subsample(pts: np.ndarray, n: int = 2048, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return pts[rng.choice(len(pts), n, replace=False)] if len(pts) > n else pts


def view_score(pts, scene=None, table=None, repeats=3, seed=0) -> float:
    """Mean over repeats of the top-10 mean score (the default quality function's rule)."""
    scene = np.zeros((0, 3), np.float32) if scene is None else scene
    obs = antipodal.prepare(pts, scene, table)
    rng = np.random.default_rng(seed)
    vals = []
    for _ in range(repeats):
        s = antipodal.detect_observation(obs, rng, CFG).scores[:10]
        vals.append(np.pad(s, (0, 10 - len(s))).mean())
    return float(np.mean(vals))


def best_grasp(pts, scene=None, table=None, seed=0, repeats=3):
    scene = np.zeros((0, 3), np.float32) if scene is None else scene
    obs = antipodal.prepare(pts, scene, table)
    rng = np.random.default_rng(seed)
    gs = [antipodal.detect_observation(obs, rng, CFG) for _ in range(repeats)]
    return max(gs, key=lambda g: g.scores[0] if len(g) else -1)


def test_both_faces_grasp_across_narrow_side():
    pts = subsample(raycast_box(HALF, np.eye(3), CENTRE, extra_faces=[(0, 1), (0, -1)]))
    g = best_grasp(pts)
    assert len(g) > 0 and g.scores[0] > 0.6
    assert np.all(g.widths <= gripper.MAX_OPENING_M + 1e-12)
    x = g.poses[0, :3, 0]
    assert abs(x[0]) > 0.95  # closing across the 4 cm side (box x = camera x)
    assert 0.04 < g.widths[0] < 0.06
    assert np.all(np.diff(g.scores) <= 0) and np.all((g.scores > 0) & (g.scores <= 1))
    R = g.poses[0, :3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_missing_far_face_lowers_score_but_still_grasps():
    both = subsample(raycast_box(HALF, np.eye(3), CENTRE, extra_faces=[(0, 1), (0, -1)]))
    one = subsample(raycast_box(HALF, np.eye(3), CENTRE, extra_faces=[(0, -1)]))
    g_one = best_grasp(one)
    assert len(g_one) > 0
    assert abs(g_one.poses[0, 0, 0]) > 0.9  # still across the narrow side
    assert g_one.scores[0] < best_grasp(both).scores[0] - 0.1
    assert view_score(one) < view_score(both)


def test_view_revealing_narrow_extent_scores_higher():
    # 20 deg: the 4 cm extent lies across the image, one big face visible at a slant.
    # 90 deg: the 4 cm extent lies along the viewing ray, hidden behind the 10 cm face.
    reveal = view_score(subsample(raycast_box(HALF, yaw(20), CENTRE)))
    hide = view_score(subsample(raycast_box(HALF, yaw(90), CENTRE)))
    assert hide > 0  # unknown depth is discounted, not forbidden
    assert reveal > 1.5 * hide


def test_nothing_wider_than_hand():
    # 10 x 10 cm face frontal, 9 cm deep: no closing fits the 8 cm stroke with observed bounds.
    pts = subsample(raycast_box((0.05, 0.05, 0.045), np.eye(3), CENTRE))
    obs = antipodal.prepare(pts, np.zeros((0, 3), np.float32))
    g = antipodal.detect_observation(obs, np.random.default_rng(0), CFG)
    assert np.all(g.widths <= gripper.MAX_OPENING_M + 1e-12)
    # closings that are seen across the image would need 10 cm: only unknown-depth ones remain
    assert len(g) == 0 or g.scores[0] <= antipodal.U_SPACE + 1e-9


def _wall(x: float) -> np.ndarray:
    """A vertical plane x = const (camera frame), 20 x 20 cm around the box, 5 mm grid."""
    a = np.arange(-0.1, 0.1, 0.005)
    Y, Z = np.meshgrid(a, a + 0.45, indexing="ij")
    return np.stack([np.full(Y.size, x), Y.ravel(), Z.ravel()], 1).astype(np.float32)


def test_wall_in_the_way_rejects_grasp():
    pts = subsample(raycast_box(HALF, np.eye(3), CENTRE, extra_faces=[(0, 1), (0, -1)]))
    assert view_score(pts) > 0.5
    # walls 5 mm outside both narrow faces leave no room for the fingers
    walls = np.concatenate([_wall(-0.025), _wall(0.025)])
    g = best_grasp(pts, scene=walls)
    if len(g):  # nothing across the narrow side survives
        assert np.all(np.abs(g.poses[:, 0, 0]) < 0.9)
    assert view_score(pts, scene=walls) < 0.3


def test_table_plane_rejects_hand_below_it():
    pts = subsample(raycast_box(HALF, np.eye(3), CENTRE, extra_faces=[(0, 1), (0, -1)]))
    # camera y points down: the plane y = 0.05 (box bottom) with n = -y (up), n.p + d = 0
    table = (np.array([0.0, -1.0, 0.0]), 0.05)
    g = best_grasp(pts, table=table)
    assert len(g) > 0
    centres, halves = collision.box_arrays(g.widths)
    corners = collision.box_corners(g.poses, centres, halves)
    assert np.all(corners[..., 1] <= 0.05 + antipodal.TABLE_TOL_M + 1e-9)


def test_deterministic_for_rng_state():
    pts = subsample(raycast_box(HALF, yaw(20), CENTRE))
    a = antipodal.detect(pts, np.zeros((0, 3)), np.random.default_rng(7), CFG)
    b = antipodal.detect(pts, np.zeros((0, 3)), np.random.default_rng(7), CFG)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.scores, b.scores)


@pytest.mark.parametrize("cfg", [CFG, CENTRED], ids=["geometric", "centred"])
def test_vectorised_matches_naive(cfg):
    CFG = cfg  # noqa: N806  (the body is the same for both configs)
    pts = subsample(raycast_box(HALF, yaw(20), CENTRE), 600)
    scene = _wall(0.06)
    table = (np.array([0.0, -1.0, 0.0]), 0.05)
    obs = antipodal.prepare(pts, scene, table)
    rng = np.random.default_rng(3)
    idx, x, phi = antipodal.sample_candidates(obs, rng, CFG)
    first = antipodal.contact_terms(obs, idx, x, CFG)["first_pass"]
    keep = np.concatenate([np.argsort(-first)[:6], np.arange(6)])  # good and arbitrary
    args = (obs, idx[keep], x[keep], phi[keep], CFG)
    P, W, S = antipodal.score_grasps(*args)
    Pn, Wn, Sn = antipodal.score_grasps_naive(*args)
    np.testing.assert_allclose(P, Pn, atol=1e-6)  # float32 working cloud
    np.testing.assert_allclose(W, Wn, atol=1e-6)
    np.testing.assert_allclose(S, Sn, atol=1e-5)
    assert S.max() > 0 and (S == 0).any()  # the comparison covers feasible and rejected


def test_box_arrays_match_gripper():
    w = np.array([0.0, 0.013, 0.05, 0.08])
    c, h = collision.box_arrays(w)
    for i, wi in enumerate(w):
        boxes = gripper.hand_boxes(wi)
        np.testing.assert_allclose(c[i], [b.center for b in boxes], atol=1e-12)
        np.testing.assert_allclose(h[i], [b.half for b in boxes], atol=1e-12)


@pytest.mark.parametrize(("seed", "P"), [(0, 0), (1, 7), (2, 64), (3, 65), (4, 700)])
def test_points_in_boxes_matches_numpy_reference(seed, P):
    """The compiled box test gives numpy's float32 answer, boundaries and chunks included."""
    rng = np.random.default_rng(seed)
    G = 40
    poses = np.tile(np.eye(4), (G, 1, 1))
    poses[:, :3, :3] = Rotation.random(G, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.uniform(-0.1, 0.1, (G, 3))
    centres, halves = collision.box_arrays(rng.uniform(0.0, 0.08, G))
    pts = rng.uniform(-0.25, 0.25, (P, 3))
    if P:  # a corner of grasp 0's first box, exactly (the <= boundary)
        corner = centres[0, 0] + halves[0, 0]
        pts[-1] = poses[0, :3, :3] @ corner + poses[0, :3, 3]
    got = collision.points_in_boxes(pts, poses, centres, halves)
    want = collision.points_in_boxes_reference(pts, poses, centres, halves)
    np.testing.assert_array_equal(got, want)
    assert got.dtype == bool and got.shape == (G,)


def _nn_clouds():
    rng = np.random.default_rng(0)
    for n in (2, 3, 50, 700, 3000):
        yield rng.random((n, 2)).astype(np.float32)
        yield (rng.normal(size=(n, 2)) * [1.0, 1e-3]).astype(np.float32)  # a thin strip
        side = int(np.sqrt(n)) + 1
        grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
        yield (grid * 0.004 + 0.3).astype(np.float32)  # a regular grid: every distance tied
        yield np.repeat(rng.random((n // 2 + 1, 2)), 2, axis=0).astype(np.float32)  # duplicates
    yield np.zeros((4, 2), np.float32)  # one point, four times
    yield np.array([[0.0, 0.0], [0.0, 1e-7], [5.0, 5.0]])  # far apart and nearly equal
    a = np.array([[0.1, 0.2], [0.3, 0.5]])
    yield np.concatenate([a, a + [0.3 * 2.0**-40, 0.0]])  # neighbours one cell edge apart


def test_nn_distances_are_the_kd_trees_bit_for_bit():
    """The grid search gives the k-d tree's nearest-other-point distances exactly: the z-buffer's
    cell and splat radius, and so every grasp, are those of the tree (ties, duplicates, strips)."""
    for uv in _nn_clouds():
        got = antipodal.nn_distances(uv)
        want = antipodal.nn_distances_reference(uv)
        assert got.dtype == np.float64 and got.shape == (len(uv),)
        np.testing.assert_array_equal(got, want)
    assert antipodal._nn_spacing(np.zeros((1, 2)), 50) == 0.0


def test_empty_and_bad_input():
    rng = np.random.default_rng(0)
    assert len(antipodal.detect(np.zeros((0, 3)), np.zeros((0, 3)), rng, CFG)) == 0
    assert len(antipodal.detect(np.full((5, 3), 0.4), np.zeros((0, 3)), rng, CFG)) == 0
    with pytest.raises(MvpError, match="obj_points"):
        antipodal.detect(np.full((50, 3), np.nan), np.zeros((0, 3)), rng, CFG)
    with pytest.raises(MvpError, match="obj_points"):
        antipodal.detect(np.zeros((50, 2)), np.zeros((0, 3)), rng, CFG)
    with pytest.raises(MvpError, match="z <= 0"):
        antipodal.detect(np.zeros((50, 3)), np.zeros((0, 3)), rng, CFG)
    with pytest.raises(MvpError, match="table"):
        antipodal.detect(
            np.full((50, 3), 0.4), np.zeros((0, 3)), rng, CFG, table=(np.zeros(3), 0.0)
        )


# --- centring: grasps far from the centre of mass slip ------------------------------------------
SMALL = (0.02, 0.025, 0.03)  # a catalog-sized box (4 x 5 x 6 cm): the hand closes on any side


def _line_distance(g, centre):
    r = centre - g.poses[:, :3, 3]
    x = g.poses[:, :3, 0]
    return np.linalg.norm(r - np.sum(r * x, axis=1, keepdims=True) * x, axis=1)


def test_centre_of_mass_estimate_looks_behind_the_visible_side():
    pts = raycast_box(SMALL, yaw(30), CENTRE)  # two faces seen, the back half hidden
    plain = np.linalg.norm(pts.mean(axis=0) - CENTRE)
    est = np.linalg.norm(antipodal.centre_of_mass_estimate(pts) - CENTRE)
    assert plain > 0.01  # the seen side's centroid sits well in front of the centre
    assert est < 0.4 * plain


def test_centring_scales_each_score_by_the_line_distance():
    pts = subsample(raycast_box(SMALL, yaw(30), CENTRE))
    obs = antipodal.prepare(pts, np.zeros((0, 3), np.float32))
    rng = np.random.default_rng(5)
    idx, x, phi = antipodal.sample_candidates(obs, rng, CFG)
    P, _, S0 = antipodal.score_grasps(obs, idx[:20], x[:20], phi[:20], CFG)
    _, _, S1 = antipodal.score_grasps(obs, idx[:20], x[:20], phi[:20], CENTRED)
    flat = P.reshape(-1, 4, 4)
    d = _line_distance(type("G", (), {"poses": flat})(), obs.centroid)
    np.testing.assert_allclose(S1.ravel(), S0.ravel() * np.exp(-((d / 0.03) ** 2)), atol=1e-12)
    assert S0.max() > 0


def test_centring_picks_grasps_through_the_centre():
    """Top-10 closing lines pass nearer the true centre with centring on (1.1 vs 1.8 cm, mean
    over three yaws of a catalog-sized box)."""
    d_plain, d_centred = [], []
    for deg in (0, 30, 60):
        pts = subsample(raycast_box(SMALL, yaw(deg), CENTRE))
        plain = best_grasp(pts)
        obs = antipodal.prepare(pts, np.zeros((0, 3), np.float32))
        rng = np.random.default_rng(0)
        centred = max(
            (antipodal.detect_observation(obs, rng, CENTRED) for _ in range(3)),
            key=lambda g: g.scores[0] if len(g) else -1,
        )
        assert len(plain) >= 10 and len(centred) >= 10
        d_plain.append(_line_distance(plain, CENTRE)[:10].mean())
        d_centred.append(_line_distance(centred, CENTRE)[:10].mean())
    assert np.mean(d_centred) < 0.75 * np.mean(d_plain)
