"""The admissible viewpoint sampler obeys every constraint and never looks top-down."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import SceneConfig, ViewsConfig
from pipeline.errors import MvpError
from pipeline.geometry import quat_to_matrix
from pipeline.sim.layout import Layout
from pipeline.views import admissible, camera_poses, offset_to_spherical, sample_positions

SCENE = SceneConfig()
LAY = Layout.from_config(SCENE)
CENTRE = np.array([0.0, SCENE.object_setback_m, SCENE.table_height_m + 0.03])


def test_sampler_obeys_ranges_walls_and_no_roll():
    cfg = ViewsConfig()
    rng = np.random.default_rng(0)
    pos = sample_positions(500, CENTRE, cfg, LAY, rng)
    az, el, dist = offset_to_spherical(pos - CENTRE)
    assert np.all(np.degrees(az) >= -60 - 1e-9) and np.all(np.degrees(az) <= 60 + 1e-9)
    assert np.all(np.degrees(el) >= -1e-9) and np.all(np.degrees(el) <= 45 + 1e-9)
    assert np.all((dist >= 0.35 - 1e-9) & (dist <= 0.6 + 1e-9))
    assert admissible(pos, CENTRE, cfg, LAY).all()
    assert np.all(pos[:, 1] < 0)  # in front of the opening, never inside a wall
    poses = camera_poses(pos, CENTRE)
    R = quat_to_matrix(poses[:, 3:])
    # camera z looks at the centre, camera x is horizontal (no roll), image y tilts to world -z
    fwd = (CENTRE - pos) / np.linalg.norm(CENTRE - pos, axis=1, keepdims=True)
    np.testing.assert_allclose(R[:, :, 2], fwd, atol=1e-9)
    np.testing.assert_allclose(R[:, 2, 0], 0.0, atol=1e-9)
    assert np.all(R[:, 2, 1] <= 1e-9)
    # never top-down: the viewing direction stays far from vertical
    assert np.all(np.abs(fwd[:, 2]) < np.sin(np.radians(46)))


def test_wall_occluded_positions_rejected():
    cfg = ViewsConfig(azimuth_deg=(-89.0, 89.0))
    rng = np.random.default_rng(1)
    pos = sample_positions(300, CENTRE, cfg, LAY, rng)
    az, _, _ = offset_to_spherical(pos - CENTRE)
    # wide azimuths are blocked by the side walls at this setback
    assert np.degrees(np.abs(az)).max() < 80
    blocked = CENTRE + np.array([0.4, 0.05, 0.0])  # beside the cabinet, behind a side wall
    assert not admissible(blocked[None], CENTRE, cfg, LAY)[0]


def test_open_table_allows_wider_views():
    lay = Layout.from_config(SceneConfig(variant="open_table"))
    cfg = ViewsConfig(azimuth_deg=(80.0, 89.0))
    pos = sample_positions(10, CENTRE, cfg, lay, np.random.default_rng(0))
    assert admissible(pos, CENTRE, cfg, lay).all()


def test_region_always_inside_walls_fails_clearly():
    cfg = ViewsConfig(azimuth_deg=(85.0, 90.0), max_tries=5)
    with pytest.raises(MvpError, match="views"):
        sample_positions(10, CENTRE, cfg, LAY, np.random.default_rng(0))


def test_empty_region_rejected_by_config():
    with pytest.raises(ValueError, match="views.azimuth_deg"):
        ViewsConfig(azimuth_deg=(10.0, -10.0))
    with pytest.raises(ValueError, match="elevation"):
        ViewsConfig(elevation_deg=(0.0, 90.0))
