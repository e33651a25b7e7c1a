"""The compiled cloud kernels (pipeline.clouds) equal their numpy specification byte for byte."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import clouds
from pipeline.config import CameraConfig, RenderConfig
from pipeline.geometry import look_at, matrix_to_quat, quat_to_matrix
from pipeline.render import (
    ViewRenderer,
    split_observation,
    split_observations,
    split_observations_reference,
)
from pipeline.sim.camera import Intrinsics

CFG = RenderConfig(scene_radius_m=0.3, scene_voxel_m=0.01)
TARGET = np.array([0.0, 0.45, -0.05])


def _model(width: int, height: int):
    import mujoco

    xml = f"""<mujoco><visual><global offwidth="{width}" offheight="{height}"/>
    <map znear="0.01" zfar="10"/></visual><statistic extent="1"/>
    <worldbody><light pos="0 0 2"/>
    <geom type="box" size="2 0.01 2" pos="0 0.7 0"/>
    <geom type="box" size="2 2 0.01" pos="0 0 -0.12"/>
    <geom type="box" size="0.01 0.3 0.3" pos="-0.2 0.45 0" euler="0 0 20"/>
    <geom type="box" size="0.03 0.03 0.06" pos="0 0.45 -0.05"/>
    <geom type="sphere" size="0.025" pos="0.04 0.43 0.03"/>
    <camera name="view" fovy="42"/></worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def _frames(width: int, height: int, n: int = 4):
    """n rendered views of the test scene: depth, geom (B, H, W), centres (B, 3), K."""
    cam = CameraConfig(width=width, height=height, fovy_deg=42.0)
    rng = np.random.default_rng(width)
    vr = ViewRenderer(_model(width, height), cam)
    depth, geom, centres = [], [], []
    for _ in range(n):
        eye = TARGET + np.array([rng.uniform(-0.25, 0.25), -0.45, rng.uniform(0.0, 0.3)])
        R = look_at(eye, TARGET)
        obs = vr.render(np.concatenate([eye, matrix_to_quat(R)]))
        depth.append(obs.depth)
        geom.append(obs.geom)
        centres.append(quat_to_matrix(matrix_to_quat(R)).T @ (TARGET - eye))
    vr.close()
    return np.stack(depth), np.stack(geom), np.array(centres), Intrinsics.from_config(cam)


def _assert_same(got, ref):
    for a, b in zip(got[0] + got[1], ref[0] + ref[1], strict=True):
        assert a.dtype == b.dtype == np.float32
        np.testing.assert_array_equal(a, b)
    assert got[2].dtype == ref[2].dtype == bool
    np.testing.assert_array_equal(got[2], ref[2])


@pytest.mark.parametrize("size", [(320, 180), (640, 360), (1280, 720)])
def test_rendered_clouds_bit_identical_to_reference(size):
    """Strides 1, 1 and 4 at these sizes; one object geom and two (the isin branch)."""
    depth, geom, centres, K = _frames(*size)
    for objects in (np.array([3]), np.array([3, 4])):
        got = split_observations(depth, geom, K, objects, centres, CFG, 10.0)
        ref = split_observations_reference(depth, geom, K, objects, centres, CFG, 10.0)
        _assert_same(got, ref)
        assert all(len(o) > 100 for o in got[0]) and all(len(s) > 500 for s in got[1])
    obs = type("Obs", (), {"depth": depth[0], "geom": geom[0]})
    one = split_observation(obs, K, [3], centres[0], CFG, 10.0)
    ref = split_observations_reference(depth[:1], geom[:1], K, [3], centres[:1], CFG, 10.0)
    _assert_same(([one[0]], [one[1]], one[2][None]), ref)


def test_random_frames_bit_identical_to_reference():
    """Random depths (many on voxel and radius boundaries' float32 neighbours) and ids."""
    rng = np.random.default_rng(0)
    K = Intrinsics(fx=234.5, fy=233.0, cx=159.5, cy=89.5, width=320, height=180)
    for trial in range(6):
        depth = rng.uniform(0.1, 0.9, (2, 180, 320)).astype(np.float32)
        if trial % 2:  # quantised depths: exact multiples of the voxel, and their neighbours
            depth = np.round(depth / 0.01).astype(np.float32) * np.float32(0.01)
            depth = np.nextafter(depth, rng.choice([-1.0, 0.0, 1.0], depth.shape).astype("f4"))
        geom = rng.integers(-1, 6, (2, 180, 320)).astype(np.int32)
        centres = np.array([[0.01, -0.02, 0.45], [-0.05, 0.03, 0.5]])
        cfg = RenderConfig(scene_radius_m=float(rng.uniform(0.05, 0.35)), scene_voxel_m=0.01)
        objects = np.array([2]) if trial < 3 else np.array([2, 5])
        got = split_observations(depth, geom, K, objects, centres, cfg, 10.0)
        ref = split_observations_reference(depth, geom, K, objects, centres, cfg, 10.0)
        _assert_same(got, ref)


def test_huge_voxel_box_falls_back_to_reference(monkeypatch):
    depth, geom, centres, K = _frames(320, 180, n=2)
    ref = split_observations_reference(depth, geom, K, np.array([3]), centres, CFG, 10.0)
    assert clouds.CloudSplitter().split(depth[0], geom[0], [3], K, centres[0], 0.3, 0.01, 1)
    monkeypatch.setattr(clouds, "CELLS_MAX", 1000)
    assert clouds.CloudSplitter().split(depth[0], geom[0], [3], K, centres[0], 0.3, 0.01, 1) is None
    _assert_same(split_observations(depth, geom, K, np.array([3]), centres, CFG, 10.0), ref)


def test_kernel_reports_a_point_outside_its_voxel_box():
    """A box that misses a kept point makes the kernel return -1 (the caller falls back)."""
    depth = np.full((4, 4), 0.5, np.float32)
    geom = np.zeros((4, 4), np.int32)
    args = dict(fx=4.0, fy=4.0, cx=1.5, cy=1.5, centre=np.array([0.0, 0.0, 0.5]), r=0.3)
    obj_out, scn_out = np.empty((16, 3), np.float32), np.empty((16, 3), np.float32)
    row = (np.empty(4, np.int32), np.empty(4, np.float32), np.empty(4, np.float32))

    def run(lo):
        table = np.zeros(10**3, np.int32)
        return clouds.split_view(
            depth, geom, np.array([7], np.int32), *args.values(), 0.5, 1,
            np.array(lo), np.array([10, 10, 10]), table, np.int32(1), obj_out, scn_out,
            np.empty((4, 4), np.uint8), *row,
        )  # fmt: skip

    assert run([-3, -3, -3]) == (0, 4)  # 16 pixels, 4 cells (x and y in two cells each)
    assert run([-3, -3, 5]) == (0, -1)


def test_decode_frame_matches_numpy():
    """Depth linearisation and the segmentation look-up, red-only and 24-bit ids."""
    rng = np.random.default_rng(1)
    zbuf = rng.uniform(0.0, 1.0, (36, 64)).astype(np.float32)
    c_lin, d_lin = -0.4997, 0.01
    for wide in (False, True):
        seg = rng.integers(0, 256 if not wide else 4, (36, 64, 3)).astype(np.uint8)
        if not wide:
            seg[..., 1:] = 0
        lut = rng.integers(-1, 50, 300).astype(np.int32)
        depth, geom = np.empty((36, 64), np.float32), np.empty((36, 64), np.int32)
        clouds.decode_frame(zbuf, seg, lut, wide, c_lin, d_lin, depth, geom)
        ref = (d_lin / (zbuf[::-1].astype(np.float64) + c_lin)).astype(np.float32)
        np.testing.assert_array_equal(depth, ref)
        ids = seg[::-1].astype(np.int32)
        sid = ids[..., 0] | (ids[..., 1] << 8) | (ids[..., 2] << 16)
        np.testing.assert_array_equal(geom, lut[np.minimum(sid, len(lut) - 1)])


def test_threads_do_not_share_buffers():
    """The kernels release the GIL: two threads splitting different frames at once (as a
    multi-threaded dask worker would) get the sequential results."""
    from concurrent.futures import ThreadPoolExecutor

    frames = [_frames(320, 180, n=3), _frames(640, 360, n=3)]
    ref = [split_observations_reference(d, g, K, [3], c, CFG, 10.0) for d, g, c, K in frames]

    def work(i):
        d, g, c, K = frames[i]
        return [split_observations(d, g, K, [3], c, CFG, 10.0) for _ in range(20)]

    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(work, [0, 1]))
    for got, r in zip(results, ref, strict=True):
        for g in got:
            _assert_same(g, r)
