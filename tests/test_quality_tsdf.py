"""The ``tsdf`` view quality: the stored cloud gives back the masked depth image exactly, so a
stored view scores as the TSDF detector sees the rendered one."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.config import ScoringConfig
from pipeline.errors import MvpError
from pipeline.geometry import table_plane
from pipeline.grasps.tsdf_detector import detect_tsdf
from pipeline.quality import StoredView, check_scores, get_quality
from pipeline.quality.tsdf import tsdf_quality, view_image
from pipeline.render import fixed_rows, split_observation
from tests.test_clouds import CFG, _frames

TABLE_Z = -0.11  # the top of tests.test_clouds' floor box, world z


@pytest.fixture(scope="module")
def rendered():
    """Two rendered 320x180 views of test_clouds' scene: depth, object mask, clouds, K."""
    depth, geom, centres, K = _frames(320, 180, n=2)
    out = []
    for b in range(2):
        obs = type("Obs", (), {"depth": depth[b], "geom": geom[b]})
        obj, scene, mask = split_observation(obs, K, [3], centres[b], CFG, 10.0)
        out.append((depth[b], mask, obj, scene))
    return out, K


def stored(obj, scene, K, cam_pose=(0, 0, 0, 1.0, 0, 0, 0), table_z=None) -> StoredView:
    attrs = {"intrinsics": K.as_dict()}
    if table_z is not None:
        attrs["table_z"] = table_z
    return StoredView("obj", 0, obj, scene, np.asarray(cam_pose, np.float64), attrs)


def test_view_image_is_the_rendered_masked_depth(rendered):
    views, K = rendered
    for depth, mask, obj, scene in views:
        assert 300 < len(obj) < 2048  # every object pixel kept, as stored
        d, m = view_image(stored(obj, scene, K))
        valid = mask & np.isfinite(depth) & (depth > 0)
        np.testing.assert_array_equal(m, valid)
        np.testing.assert_array_equal(d[m], depth[m].astype(np.float32))
        assert d.dtype == np.float32 and not d[~m].any()


def test_stored_view_scores_as_the_detector_sees_the_render(rendered):
    """Same rng: the grasps from the reconstructed image equal those from the render."""
    views, K = rendered
    intr = (K.fx, K.fy, K.cx, K.cy)
    for depth, mask, obj, scene in views:
        a = detect_tsdf(depth, mask, intr, scene.astype(np.float64), np.random.default_rng(3))
        d, m = view_image(stored(obj, scene, K))
        b = detect_tsdf(d, m, intr, scene.astype(np.float64), np.random.default_rng(3))
        assert len(a) > 0
        for f in dataclasses.fields(a):
            np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))


def test_quality_in_unit_range_deterministic_and_registered(rendered):
    views, K = rendered
    cfg = ScoringConfig(quality="tsdf", repeats=2, top_k=10)
    assert get_quality("tsdf") is tsdf_quality
    depth, mask, obj, scene = views[0]
    v = stored(obj, scene, K, table_z=TABLE_Z)
    assert v.table_plane() is not None
    q = check_scores(tsdf_quality(v, np.random.default_rng(1), cfg), v, cfg)
    assert q.shape == (2,) and np.all(q > 0)
    np.testing.assert_array_equal(q, tsdf_quality(v, np.random.default_rng(1), cfg))
    # the detector's own score, top-10 mean: the same number from the render's image
    g = detect_tsdf(
        depth,
        mask,
        (K.fx, K.fy, K.cx, K.cy),
        scene.astype(np.float64),
        np.random.default_rng(1),
        table_plane(v.cam_pose, TABLE_Z),
    )
    top = np.sort(g.scores)[::-1][:10]
    assert q[0] == pytest.approx(top.sum() / 10)


def test_unseen_and_subsampled_views(rendered):
    views, K = rendered
    cfg = ScoringConfig(quality="tsdf", repeats=1)
    empty = stored(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), K)
    d, m = view_image(empty)
    assert not m.any() and not d.any()
    assert tsdf_quality(empty, np.random.default_rng(0), cfg).tolist() == [0.0]
    # a view with more object pixels than render.n_points keeps a random subset: holes
    depth, mask, obj, scene = views[0]
    sub, n = fixed_rows(obj, len(obj) // 2, np.random.default_rng(0))
    d, m = view_image(stored(sub[:n], scene, K))
    assert m.sum() == n and np.all(mask[m])


def test_points_off_the_image_are_refused(rendered):
    views, K = rendered
    obj = views[0][2].copy()
    obj[0, 0] += 5.0  # far right of the image
    with pytest.raises(MvpError, match="outside the 320x180 image"):
        view_image(stored(obj, views[0][3], K))
    obj[0] = (0.0, 0.0, -0.1)
    with pytest.raises(MvpError, match="z <= 0"):
        view_image(stored(obj, views[0][3], K))
