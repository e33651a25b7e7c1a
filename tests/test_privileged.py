"""The privileged ceiling (``model.privileged_pose``): the object's true pose as an input token.

What must hold: :func:`geometry.object_in_camera` is the inverse of the camera's pose in the
object frame; a privileged ``world`` model's answer in the world does not depend on how the
camera is turned about its centre (the token is rotated into the input frame with the cloud);
the token changes the answer, a privileged model refuses to run without it, and a model without
the flag ignores it; checkpoints without the flag are stored as before the key existed; the loader
serves the token from the stored poses; ``mvp predict`` passes ``--obj-pose``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import zarr
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from pipeline import geometry
from pipeline.config import ModelConfig, TrainConfig
from pipeline.dataset.loader import SamplesDataset, make_loader
from pipeline.errors import MvpError
from pipeline.inference import checkpoint_payload, load_model, params_hash, predict, preprocess
from pipeline.model.mvpnet import build_model, token_count
from pipeline.optimum import positions_in_object
from stages.cli import app
from tests.samples_fixture import write_synthetic_samples
from tests.test_frames import TINY, _inputs, _quats, _world_target
from tests.test_predict import POSE, K, _frame

B = 3


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.uniform(-0.5, 0.5, (n, 3)), _quats(n, seed)], axis=1)


def test_object_in_camera_inverts_the_camera_pose_in_the_object_frame():
    cam, obj = _poses(5, 1), _poses(5, 2)
    rel = geometry.object_in_camera(cam, obj)
    assert rel.shape == (5, 9)
    p, c0, c1 = rel[:, :3], rel[:, 3:6], rel[:, 6:]
    R_rel = geometry.quat_to_matrix(cam[:, 3:]).transpose(0, 2, 1) @ geometry.quat_to_matrix(
        obj[:, 3:]
    )
    np.testing.assert_allclose(np.stack([c0, c1], axis=-1), R_rel[..., :2], atol=1e-12)
    # the camera in the object frame is -R_relᵀ p: the quantity the labels are made of
    cam_in_obj = np.stack([positions_in_object(cam[i : i + 1], obj[i])[0] for i in range(5)])
    np.testing.assert_allclose(-np.einsum("nji,nj->ni", R_rel, p), cam_in_obj, atol=1e-12)
    # one pose at a time gives the same
    np.testing.assert_allclose(geometry.object_in_camera(cam[0], obj[0]), rel[0], atol=1e-15)


def test_privileged_world_model_ignores_the_camera_rotation_about_its_centre():
    torch.manual_seed(0)
    cfg = ModelConfig(**TINY, input_frame="world", modalities="points", privileged_pose=True)
    net = build_model(cfg).double().eval()
    _, points = _inputs()
    q, r = _quats(B, 4), _quats(B, 5)
    q2 = geometry.quat_mul(q, r)  # each camera turned about its own centre
    p2 = torch.einsum("nji,npj->npi", torch.from_numpy(geometry.quat_to_matrix(r)), points)
    obj = _poses(B, 6)
    cam1 = np.concatenate([np.zeros((B, 3)), q], axis=1)
    cam2 = np.concatenate([np.zeros((B, 3)), q2], axis=1)
    rel1 = torch.from_numpy(geometry.object_in_camera(cam1, obj))
    rel2 = torch.from_numpy(geometry.object_in_camera(cam2, obj))
    with torch.no_grad():
        out1 = net(None, points, torch.from_numpy(q), rel1)
        out2 = net(None, p2, torch.from_numpy(q2), rel2)
    t1, R1 = _world_target(q, *out1)
    t2, R2 = _world_target(q2, *out2)
    np.testing.assert_allclose(t1, t2, atol=1e-9)
    np.testing.assert_allclose(R1, R2, atol=1e-9)
    # the token is not rotated with the cloud if it were read in camera axes: a different answer
    with torch.no_grad():
        out_bad = net(None, p2, torch.from_numpy(q2), rel1)
    assert np.abs(_world_target(q2, *out_bad)[0] - t1).max() > 1e-6


@pytest.mark.parametrize("frame", ["camera", "world"])
def test_the_token_counts_changes_the_answer_and_is_required(frame):
    torch.manual_seed(0)
    cfg = ModelConfig(**TINY, input_frame=frame, privileged_pose=True)
    net = build_model(cfg).eval()
    mask, points = (x.float() for x in _inputs())
    q = torch.from_numpy(_quats(B, 7)).float()
    cam_q = None if frame == "camera" else q
    rel = torch.from_numpy(geometry.object_in_camera(_poses(B, 8), _poses(B, 9))).float()
    assert (
        token_count(cfg, 32)
        == token_count(cfg.model_copy(update={"privileged_pose": False}), 32) + 1
    )
    with torch.no_grad():
        a = net(mask, points, cam_q, rel)[0]
        b = net(mask, points, cam_q, rel.flip(0))[0]
    assert (a - b).abs().max() > 1e-5
    with pytest.raises(ValueError, match="needs obj_rel"):
        net(mask, points, cam_q)
    # without the flag the network has no such input: obj_rel is ignored
    plain = build_model(cfg.model_copy(update={"privileged_pose": False})).eval()
    with torch.no_grad():
        torch.testing.assert_close(plain(mask, points, cam_q, rel), plain(mask, points, cam_q))
    # and it trains: every parameter gets a gradient
    net.train()
    dt, dq = net(mask, points, cam_q, rel)
    (dt.sum() + dq.sum()).backward()
    assert all(p.grad is not None for p in net.parameters())


def test_checkpoints_store_the_flag_only_when_set(tmp_path):
    plain = ModelConfig(**TINY)
    payload = checkpoint_payload(build_model(plain), plain, 32, 32, "h")
    assert "privileged_pose" not in payload["model_config"]
    legacy = plain.model_dump(mode="json")
    for key in ("privileged_pose", "critic"):  # how every checkpoint before the keys stored it
        del legacy[key]
    assert payload["model_config"] == legacy
    priv = plain.model_copy(update={"privileged_pose": True})
    assert params_hash(priv, TrainConfig()) != params_hash(plain, TrainConfig())
    torch.save(checkpoint_payload(build_model(priv), priv, 32, 32, "h"), tmp_path / "p.pt")
    assert load_model(tmp_path / "p.pt").cfg.privileged_pose
    with pytest.raises(MvpError, match="model.privileged_pose: checkpoint True, params False"):
        load_model(tmp_path / "p.pt", plain)


def test_loader_serves_the_object_pose_in_the_camera_frame(tmp_path):
    store = write_synthetic_samples(
        tmp_path / "s.zarr", 8, 3, n_points=16, mask_size=16, shard_size=4
    )
    g = zarr.open_group(store, mode="r")["train"]
    want = geometry.object_in_camera(np.asarray(g["cam_pose"][:]), np.asarray(g["obj_pose"][:]))
    got = torch.cat(
        [b["obj_rel"] for b in make_loader(SamplesDataset(store, "train", shuffle=False), 3)]
    ).numpy()
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_predict_takes_the_object_pose(tmp_path):
    cfg = ModelConfig(**TINY, input_frame="world", privileged_pose=True)
    torch.manual_seed(0)
    net = build_model(cfg).eval()
    torch.save(
        checkpoint_payload(net, cfg, 32, 32, params_hash(cfg, TrainConfig())), tmp_path / "p.pt"
    )
    depth, mask = _frame()
    from PIL import Image

    Image.fromarray(np.round(depth * 1000).astype(np.uint16)).save(tmp_path / "depth.png")
    Image.fromarray(mask.astype(np.uint8) * 255).save(tmp_path / "mask.png")
    obj = [0.12, -0.05, 1.0, *Rotation.from_euler("z", 0.7).as_quat(scalar_first=True)]
    args = ["predict", "--depth", str(tmp_path / "depth.png"), "--mask", str(tmp_path / "mask.png")]
    args += ["--checkpoint", str(tmp_path / "p.pt"), *[x for kv in K.items() for x in kv]]
    res = CliRunner().invoke(
        app, [*args, "--cam-pose", *map(str, POSE), "--obj-pose", *map(str, obj)]
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    model = load_model(tmp_path / "p.pt")
    inputs = preprocess(mask, depth=depth, intrinsics=(60, 60, 32, 24), n_points=32, mask_size=32)
    rel = geometry.object_in_camera(np.array(POSE), np.array(obj))
    dt_ref, _ = predict(model, *inputs, np.array(POSE[3:]), rel)
    np.testing.assert_allclose(out["delta_t"], dt_ref, atol=1e-6)
    with pytest.raises(MvpError, match="privileged ceiling .* pass --obj-pose"):
        predict(model, *inputs, np.array(POSE[3:]))
    for extra, msg in (
        (["--cam-pose", *map(str, POSE)], "pass --obj-pose"),
        (["--obj-pose", *map(str, obj)], "--obj-pose needs --cam-pose"),
    ):
        res = CliRunner().invoke(app, [*args, *extra])
        assert res.exit_code == 2 and msg in res.output, res.output
