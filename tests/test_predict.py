"""`mvp predict` on a synthetic frame written to disk, and its one-line errors for bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml
from PIL import Image
from typer.testing import CliRunner

from pipeline import geometry
from pipeline.config import ModelConfig, TrainConfig
from pipeline.errors import MvpError
from pipeline.inference import (
    checkpoint_payload,
    load_model,
    params_hash,
    predict,
    preprocess,
    preprocess_observation,
    resize_mask,
    target_pose,
)
from pipeline.model.mvpnet import build_model
from pipeline.sim.camera import backproject
from stages.cli import app

# the paper's camera-frame model (no pose needed); ``world.pt`` below is the default frame's
CFG = ModelConfig(width=16, layers=1, heads=2, centroids=4, mask_base_width=4, input_frame="camera")
K = {"--fx": "60", "--fy": "60", "--cx": "32", "--cy": "24"}
POSE = [0.1, -0.4, 0.6, 0.9238795, -0.3826834, 0.0, 0.0]


def _frame(h: int = 48, w: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """A tilted plate 45 cm in front of the camera: depth (H, W) metres and its mask."""
    v, u = np.mgrid[0:h, 0:w]
    mask = (abs(u - 30) < 12) & (abs(v - 26) < 9)
    depth = np.where(mask, 0.45 + 0.002 * (u - 30), 0.0)
    return depth, mask


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("frame")
    depth, mask = _frame()
    Image.fromarray(np.round(depth * 1000).astype(np.uint16)).save(d / "depth.png")
    np.save(d / "depth.npy", depth)
    Image.fromarray(mask.astype(np.uint8) * 255).save(d / "mask.png")
    Image.fromarray(np.zeros_like(mask, dtype=np.uint8)).save(d / "empty.png")
    Image.fromarray(np.ones((20, 20), dtype=np.uint8)).save(d / "small.png")
    torch.manual_seed(0)
    net = build_model(CFG).eval()
    torch.save(checkpoint_payload(net, CFG, 32, 32, params_hash(CFG, TrainConfig())), d / "m.pt")
    world = CFG.model_copy(update={"input_frame": "world"})
    net_w = build_model(world).eval()
    torch.save(
        checkpoint_payload(net_w, world, 32, 32, params_hash(world, TrainConfig())), d / "world.pt"
    )
    (d / "params.yaml").write_text(yaml.safe_dump({"model": CFG.model_dump()}))
    other = CFG.model_copy(update={"heads": 4})
    (d / "other.yaml").write_text(yaml.safe_dump({"model": other.model_dump()}))
    return d


def _invoke(files, *extra, depth="depth.png", mask="mask.png", ckpt="m.pt"):
    args = ["predict", "--depth", str(files / depth), "--mask", str(files / mask)]
    args += ["--checkpoint", str(files / ckpt)]
    for k, v in K.items():
        args += [k, v]
    return CliRunner().invoke(app, [*args, *extra])


def test_predict_command_outputs_delta_and_target_pose(files):
    res = _invoke(files, "--cam-pose", *map(str, POSE), "--params", str(files / "params.yaml"))
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    dt, dq = np.array(out["delta_t"]), np.array(out["delta_q"])
    assert dt.shape == (3,) and np.isclose(np.linalg.norm(dq), 1.0) and dq[0] >= 0

    model = load_model(files / "m.pt", CFG)
    depth, mask = _frame()
    inputs = preprocess(mask, depth=depth, intrinsics=(60, 60, 32, 24), n_points=32, mask_size=32)
    dt_ref, dq_ref = predict(model, *inputs)
    assert np.allclose(dt, dt_ref, atol=1e-6) and np.allclose(dq, dq_ref, atol=1e-6)
    assert np.allclose(out["target_pose"], target_pose(np.array(POSE), dt_ref, dq_ref), atol=1e-6)

    res_npy = _invoke(files, depth="depth.npy")
    assert res_npy.exit_code == 0, res_npy.output
    out_npy = json.loads(res_npy.stdout.strip().splitlines()[-1])
    assert "target_pose" not in out_npy
    assert np.allclose(out_npy["delta_t"], dt, atol=2e-3)  # mm rounding of the PNG


def test_predict_command_gives_the_pose_to_a_world_frame_model(files):
    res = _invoke(files, "--cam-pose", *map(str, POSE), ckpt="world.pt")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    model = load_model(files / "world.pt")
    depth, mask = _frame()
    inputs = preprocess(mask, depth=depth, intrinsics=(60, 60, 32, 24), n_points=32, mask_size=32)
    dt_ref, dq_ref = predict(model, *inputs, np.array(POSE[3:]))
    assert np.allclose(out["delta_t"], dt_ref, atol=1e-6)
    # the pose changes the answer: the same observation from a camera turned 90 degrees in yaw
    turned = geometry.quat_mul(geometry.yaw_quat(np.pi / 2), np.array(POSE[3:]))
    dt_turned, _ = predict(model, *inputs, turned)
    assert np.abs(dt_turned - dt_ref).max() > 1e-4
    with pytest.raises(MvpError, match="needs the camera's pose; pass --cam-pose"):
        predict(model, *inputs)


@pytest.mark.parametrize(
    ("kwargs", "extra", "message"),
    [
        ({"mask": "small.png"}, [], "differ in size"),
        ({"mask": "empty.png"}, [], "mask: empty"),
        ({"ckpt": "missing.pt"}, [], "no checkpoint"),
        ({}, ["--params", "OTHER"], "model.heads: checkpoint 2, params 4"),
        ({"ckpt": "params.yaml"}, [], "not an MVPNet checkpoint"),
        ({"ckpt": "world.pt"}, [], "'world' frame (model.input_frame) and needs the camera's pose"),
    ],
)
def test_predict_bad_input_is_one_error_line(files, kwargs, extra, message):
    extra = [str(files / "other.yaml") if e == "OTHER" else e for e in extra]
    res = _invoke(files, *extra, **kwargs)
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]


def test_resize_mask_letterboxes_and_keeps_tiny_objects():
    m = np.zeros((40, 80), dtype=bool)
    m[:, 40:] = True  # right half of a wide image
    out = resize_mask(m, 16)
    assert out.shape == (16, 16) and out.dtype == np.uint8
    assert out[:4].sum() == 0 and out[12:].sum() == 0  # letterbox bands
    assert out[6:10, 8:].all() and not out[6:10, :8].any()
    dot = np.zeros((200, 200), dtype=bool)
    dot[100, 100] = True
    assert resize_mask(dot, 16).sum() == 1


def test_preprocess_observation_samples_pads_and_is_seeded():
    rng = np.random.default_rng
    depth, mask = _frame()
    pts = backproject(depth, (60, 60, 32, 24), mask)
    assert len(pts) == mask.sum() and np.allclose(pts[:, 2], depth[mask])
    m1, p1 = preprocess_observation(mask, pts, 64, 32, rng(1), 0.2)
    m2, p2 = preprocess_observation(mask, pts, 64, 32, rng(1), 0.2)
    assert m1.shape == (32, 32) and p1.shape == (64, 3) and p1.dtype == np.float32
    assert np.array_equal(p1, p2) and np.array_equal(m1, m2)
    assert len(np.unique(p1, axis=0)) == 64  # FPS picks distinct points
    _, few = preprocess_observation(mask, pts[:5], 12, 32, rng(0), 0.0)
    assert few.shape == (12, 3) and len(np.unique(few, axis=0)) == 5  # padded by repetition
    with pytest.raises(MvpError, match="no valid point"):
        preprocess_observation(mask, np.full((4, 3), np.nan), 8, 32, rng(0), 0.0)
    with pytest.raises(MvpError, match="mask: empty"):
        preprocess_observation(np.zeros_like(mask), pts, 8, 32, rng(0), 0.0)


@pytest.mark.parametrize("n", [3000, 9000])
def test_sample_points_covers_the_cloud_like_exhaustive_fps(n):
    """The bucket FPS of preprocessing leaves no point farther from the sample than exhaustive
    FPS (the model's reference implementation) does, within 15 %."""
    from scipy.spatial import cKDTree

    from pipeline.dataset.preprocess import sample_points
    from pipeline.model.pointnet2 import farthest_point_sample

    pts = np.random.default_rng(n).normal(size=(n, 3)).astype(np.float32) * [0.03, 0.02, 0.01]
    out = sample_points(pts, 256, start=7)
    assert out.shape == (256, 3) and len(np.unique(out, axis=0)) == 256
    assert cKDTree(pts).query(out)[0].max() < 1e-7  # rows of the input
    ref = pts[farthest_point_sample(torch.from_numpy(pts)[None], 256)[0].numpy()]
    cover, cover_ref = (cKDTree(s).query(pts)[0].max() for s in (out, ref))
    assert cover <= 1.15 * cover_ref
    assert np.array_equal(out, sample_points(pts, 256, start=7))


def test_target_pose_inverts_the_label():
    from pipeline import geometry

    t_cam, q_cam = np.array(POSE[:3]), np.array(POSE[3:]) / np.linalg.norm(POSE[3:])
    t_best = np.array([0.0, -0.3, 0.7])
    q_t = geometry.target_orientation(t_best, np.array([0.0, 0.0, 0.45]))
    dt, dq = geometry.delta_pose(t_cam, q_cam, t_best, q_t)
    pose = target_pose(np.concatenate([t_cam, q_cam]), dt, dq)
    assert np.allclose(pose[:3], t_best) and geometry.quat_angle(pose[3:], q_t) < 1e-6
    with pytest.raises(MvpError, match="cam_pose"):
        target_pose(np.zeros(7), dt, dq)
