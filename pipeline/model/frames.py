"""The frame MVPNet sees the cloud in (``model.input_frame``), in torch, batched.

A robot knows its camera's pose; the paper builds its cloud "using the camera extrinsics and
intrinsics".  In the camera frame alone, where gravity is and which way the camera faces the
workspace are nearly invisible (docs/architecture.md, "The network's input frame"), so a
world-frame rule such as "go frontal and high" cannot be expressed.  The frames:

``camera``
    the OpenCV camera frame (x right, y down, z forward): the cloud as rendered, Δt and Δq as
    stored.  The paper's formulation.
``gravity``
    camera-centred, z up (world), x the camera's heading (its optical axis projected onto the
    horizontal plane).  Removes the camera's roll and pitch, keeps the azimuth relative to the
    workspace hidden: for robots whose world yaw means nothing.
``world``
    camera-centred, the world's (robot base's) axes.  The azimuth relative to the workspace is
    visible too.

For a non-camera frame F with rotation R = R_F←cam (quaternion q_R), MVPNet rotates the cloud
into F (p_F = R p), predicts Δt_F and the target camera's orientation q_F in F's axes, and maps
them back: Δt = Rᵀ Δt_F and Δq = q_R* ⊗ q_F.  Both outputs are functions of what F shows (the
labels' target is a look-at from the new position, itself a world-frame quantity), so a points
model's target pose in the world depends on the world-axis cloud only; a rotation *relative* to
the current camera (Δq_F ⊗ q_R) would need q_R, which a cloud seen from the same centre does not
reveal.  The head starts at :data:`START_QUAT`, a level camera looking along F's +x (for
``gravity``: the current heading).
The network's outputs are therefore always the camera-frame ΔT of paper Eq. 2: labels, loss
(invariant: a fixed rotation preserves L2 and geodesic distances), metrics and ``target_pose``
are unchanged.  A mask-only model gets the camera's orientation in F (the first two columns
of R) as a token instead; a model with points sees it through the rotated cloud, so its answer
in the world depends on the world-axis cloud only.
"""

from __future__ import annotations

import torch

FRAMES = ("camera", "gravity", "world")
#: the pose frames' starting orientation: camera axes (x, y, z) = (-y_F, -z_F, +x_F), w-x-y-z
START_QUAT = (0.5, -0.5, 0.5, -0.5)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a ⊗ b, (..., 4) w-x-y-z."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) unit w-x-y-z -> (..., 3, 3)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def frame_quat(cam_q: torch.Tensor, frame: str) -> torch.Tensor:
    """cam_q (B, 4): the camera's orientation in the world (OpenCV axes) -> q_R (B, 4), the
    rotation from camera axes to ``frame``'s axes (identity for ``camera``)."""
    if frame not in FRAMES:
        raise ValueError(f"model.input_frame={frame!r}: use one of {FRAMES}")
    q = cam_q / cam_q.norm(dim=-1, keepdim=True)
    if frame == "camera":
        return torch.zeros_like(q) + q.new_tensor([1.0, 0.0, 0.0, 0.0])
    if frame == "world":
        return q
    # gravity: undo the heading ψ of the optical axis (the camera's z in the world)
    z = quat_to_matrix(q)[..., :, 2]  # (B, 3)
    fwd = z[..., :2]
    # looking straight down (or up), the heading is the image's up direction (-y) instead
    up_img = -quat_to_matrix(q)[..., :2, 1]
    flat = fwd.norm(dim=-1, keepdim=True) < 1e-6
    fwd = torch.where(flat, up_img, fwd)
    psi = torch.atan2(fwd[..., 1], fwd[..., 0])  # (B,)
    half = -0.5 * psi
    yaw = torch.stack([half.cos(), torch.zeros_like(half), torch.zeros_like(half), half.sin()], -1)
    return quat_mul(yaw, q)


def frame_rotation(cam_q: torch.Tensor, frame: str) -> tuple[torch.Tensor, torch.Tensor]:
    """cam_q (B, 4) -> (R (B, 3, 3), q_R (B, 4)): camera axes -> ``frame``'s axes; a camera-frame
    cloud p (B, P, 3) is ``p @ R.transpose(-1, -2)`` there."""
    q_r = frame_quat(cam_q, frame)
    return quat_to_matrix(q_r), q_r


def from_frame(
    dt_f: torch.Tensor, q_f: torch.Tensor, R: torch.Tensor, q_r: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Δt_F (B, 3) and the target orientation q_F (B, 4) in F's axes -> the camera-frame Δt, Δq
    of paper Eq. 2."""
    dt = (R.transpose(-1, -2) @ dt_f.unsqueeze(-1)).squeeze(-1)
    return dt, quat_mul(quat_conj(q_r), q_f)
