"""model.input_frame: the frames built with the camera's orientation (pipeline/model/frames.py).

What must hold exactly (up to float rounding): the torch quaternion helpers agree with
``pipeline.geometry``; a ``world`` model's target pose in the world does not depend on how the
camera is rotated about its own centre (it sees the same world-axis cloud); a ``gravity`` model's
camera-frame output does not change when the whole scene and camera turn about world z; and a
model that needs the pose refuses to run without it.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from pipeline import geometry
from pipeline.config import ModelConfig
from pipeline.model import frames
from pipeline.model.mvpnet import build_model, token_count

TINY = {"width": 16, "layers": 1, "heads": 2, "centroids": 4, "mask_base_width": 4}
B, P, M = 3, 64, 32


def _quats(n: int, seed: int) -> np.ndarray:
    return geometry.canonical_quat(Rotation.random(n, random_state=seed).as_quat(scalar_first=True))


def _inputs(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    mask = (torch.rand(B, 1, M, M, generator=g) > 0.7).float()
    points = torch.randn(B, P, 3, generator=g, dtype=torch.float64) * 0.03
    points += torch.tensor([0.05, -0.02, 0.45], dtype=torch.float64)
    return mask.double(), points


def _world_target(cam_q: np.ndarray, dt: torch.Tensor, dq: torch.Tensor):
    """Camera at the origin: the target position and orientation (matrix) in the world."""
    R = geometry.quat_to_matrix(cam_q)
    t = np.einsum("nij,nj->ni", R, dt.detach().numpy())
    R_t = R @ geometry.quat_to_matrix(dq.detach().numpy())
    return t, R_t


def test_torch_quaternions_agree_with_geometry():
    a, b = _quats(5, 1), _quats(5, 2)
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    np.testing.assert_allclose(frames.quat_mul(ta, tb).numpy(), geometry.quat_mul(a, b), atol=1e-12)
    np.testing.assert_allclose(
        frames.quat_to_matrix(ta).numpy(), geometry.quat_to_matrix(a), atol=1e-12
    )
    np.testing.assert_allclose(frames.quat_conj(ta).numpy(), geometry.quat_conj(a))


def test_frame_rotations():
    q = torch.from_numpy(_quats(6, 3))
    R_cam, _ = frames.frame_rotation(q, "camera")
    torch.testing.assert_close(R_cam, torch.eye(3, dtype=q.dtype).expand(6, 3, 3))
    R_world, _ = frames.frame_rotation(q, "world")
    torch.testing.assert_close(R_world, frames.quat_to_matrix(q))
    # gravity: camera axes expressed in a z-up frame whose x is the optical axis' heading
    R_g, _ = frames.frame_rotation(q, "gravity")
    R_wc = frames.quat_to_matrix(q)
    z_world, z_g = R_wc[..., :, 2], R_g[..., :, 2]
    torch.testing.assert_close(z_g[..., 2], z_world[..., 2])  # same elevation: z is world z
    assert torch.all(z_g[..., 1].abs() < 1e-9) and torch.all(z_g[..., 0] >= 0)  # heading = +x
    with pytest.raises(ValueError, match="input_frame"):
        frames.frame_quat(q, "base")


def test_gravity_heading_of_a_camera_looking_straight_down():
    # optical axis = world -z; image up (-y) along world +y: heading +90 degrees
    R_wc = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    q = torch.from_numpy(geometry.matrix_to_quat(R_wc))[None]
    R_g, _ = frames.frame_rotation(q, "gravity")
    up_img = -R_g[0, :, 1]
    torch.testing.assert_close(up_img, torch.tensor([1.0, 0.0, 0.0], dtype=q.dtype))


def test_world_model_target_ignores_the_camera_rotation_about_its_centre():
    torch.manual_seed(0)
    net = build_model(ModelConfig(**TINY, input_frame="world")).double().eval()
    mask, points = _inputs()
    q = _quats(B, 4)
    r = _quats(B, 5)  # turn each camera about its own centre: q' = q r, p' = R_rᵀ p
    q2 = geometry.quat_mul(q, r)
    p2 = torch.einsum("nji,npj->npi", torch.from_numpy(geometry.quat_to_matrix(r)), points)
    # rotating about the optical centre keeps the rays, so the world-axis cloud is the same;
    # the mask image would move, so exact invariance is a property of the points model
    net_pts = build_model(ModelConfig(**TINY, input_frame="world", modalities="points"))
    net_pts = net_pts.double().eval()
    with torch.no_grad():
        out1 = net_pts(None, points, torch.from_numpy(q))
        out2 = net_pts(None, p2, torch.from_numpy(q2))
    t1, R1 = _world_target(q, *out1)
    t2, R2 = _world_target(q2, *out2)
    np.testing.assert_allclose(t1, t2, atol=1e-9)
    np.testing.assert_allclose(R1, R2, atol=1e-9)
    # and the camera-frame model is not invariant (it cannot know the rotation)
    cam = build_model(ModelConfig(**TINY, modalities="points", input_frame="camera"))
    cam = cam.double().eval()
    with torch.no_grad():
        c1, c2 = cam(None, points), cam(None, p2)
    t1c, _ = _world_target(q, *c1)
    t2c, _ = _world_target(q2, *c2)
    assert np.abs(t1c - t2c).max() > 1e-4
    assert torch.isfinite(net(mask, points, torch.from_numpy(q))[0]).all()


def test_gravity_model_output_ignores_a_turn_of_the_world_about_z():
    torch.manual_seed(0)
    net = build_model(ModelConfig(**TINY, input_frame="gravity")).double().eval()
    mask, points = _inputs()
    q = _quats(B, 6)
    yaw = np.stack([geometry.yaw_quat(a) for a in (0.4, -1.2, 2.5)])
    q2 = geometry.quat_mul(yaw, q)  # camera and scene turned together: the cloud is unchanged
    with torch.no_grad():
        dt1, dq1 = net(mask, points, torch.from_numpy(q))
        dt2, dq2 = net(mask, points, torch.from_numpy(q2))
    torch.testing.assert_close(dt1, dt2)
    np.testing.assert_allclose(geometry.quat_angle(dq1.numpy(), dq2.numpy()), 0, atol=1e-6)
    # the world model does see the turn
    wnet = build_model(ModelConfig(**TINY, input_frame="world")).double().eval()
    with torch.no_grad():
        w1 = wnet(mask, points, torch.from_numpy(q))[0]
        w2 = wnet(mask, points, torch.from_numpy(q2))[0]
    assert (w1 - w2).abs().max() > 1e-4


@pytest.mark.parametrize("modalities", ["points_mask", "points", "mask"])
@pytest.mark.parametrize("frame", ["gravity", "world"])
def test_pose_frames_train_and_count_their_token(modalities, frame):
    torch.manual_seed(0)
    cfg = ModelConfig(**TINY, modalities=modalities, input_frame=frame)
    net = build_model(cfg)
    mask, points = _inputs()
    q = torch.from_numpy(_quats(B, 7)).float()
    dt, dq = net(mask.float(), points.float(), q)
    assert dt.shape == (B, 3) and torch.allclose(dq.norm(dim=-1), torch.ones(B), atol=1e-5)
    (dt.sum() + dq.sum()).backward()
    assert all(p.grad is not None for p in net.parameters())
    base = token_count(ModelConfig(**TINY, modalities=modalities, input_frame="camera"), M)
    assert token_count(cfg, M) == base + (modalities == "mask")  # the pose token: mask only
    with pytest.raises(ValueError, match="needs cam_q"):
        net(mask.float(), points.float())


def test_pose_frame_starts_level_along_the_heading():
    """With the head's weights at zero, a gravity model's target camera keeps its position and
    looks level along the current camera's heading (:data:`frames.START_QUAT`)."""
    torch.manual_seed(0)
    net = build_model(ModelConfig(**TINY, input_frame="gravity")).double().eval()
    torch.nn.init.zeros_(net.head.net[-1].weight)
    mask, points = _inputs()
    q = _quats(B, 8)
    dt, dq = net(mask, points, torch.from_numpy(q))
    torch.testing.assert_close(dt, torch.zeros_like(dt))
    _, R_t = _world_target(q, dt, dq)
    z_now, z_t = geometry.quat_to_matrix(q)[..., :, 2], R_t[..., :, 2]
    heading = z_now[:, :2] / np.linalg.norm(z_now[:, :2], axis=1, keepdims=True)
    np.testing.assert_allclose(z_t[:, :2], heading, atol=1e-9)
    np.testing.assert_allclose(z_t[:, 2], 0.0, atol=1e-9)
    np.testing.assert_allclose(R_t[..., 2, 1], -1.0, atol=1e-9)  # image y (down) = world -z
