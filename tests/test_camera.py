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
