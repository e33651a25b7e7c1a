"""Points-in-oriented-boxes tests for the hand's collision boxes, shared by grasp detectors.

A grasp is a 4x4 pose ``T`` (grasp frame in some frame F, convention of
:mod:`pipeline.grasps.gripper`); its boxes are :func:`gripper.hand_boxes` in the grasp frame.
Everything here is vectorised over grasps and points: a detector calls it once per detection.
"""

from __future__ import annotations

import numpy as np

from pipeline.grasps import gripper

# Corner signs of a unit box, (8, 3).
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)


def _boxes_at(width: float) -> tuple[np.ndarray, np.ndarray]:
    boxes = gripper.hand_boxes(width)
    return np.array([b.center for b in boxes], float), np.array([b.half for b in boxes], float)


def box_arrays(openings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hand boxes of each grasp at its opening.

    openings: (G,) metres -> centres (G, B, 3) and half extents (G, B, 3), grasp frame, where B
    is the number of boxes :func:`gripper.hand_boxes` returns (fingers, then palm).  The boxes
    are affine in the (clipped) opening, so they are interpolated between the closed and the
    fully open hand instead of calling ``hand_boxes`` per grasp (``test_box_arrays_match``
    checks the two agree).
    """
    w = np.clip(np.asarray(openings, dtype=np.float64), 0.0, gripper.MAX_OPENING_M)
    c0, h0 = _boxes_at(0.0)
    c1, h1 = _boxes_at(gripper.MAX_OPENING_M)
    a = (w / gripper.MAX_OPENING_M)[:, None, None]
    return c0 + a * (c1 - c0), h0 + a * (h1 - h0)


def sweep(
    centres: np.ndarray, halves: np.ndarray, back: float = gripper.PREGRASP_OFFSET_M
) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (..., B, 3) extended ``back`` metres along -z: the approach from the pre-grasp
    (vectorised :func:`gripper.swept`)."""
    c, h = centres.copy(), halves.copy()
    c[..., 2] -= back / 2
    h[..., 2] += back / 2
    return c, h


def points_in_boxes(
    points: np.ndarray, poses: np.ndarray, centres: np.ndarray, halves: np.ndarray
) -> np.ndarray:
    """Which grasps have any of the points inside any of their boxes.

    points: (P, 3) in frame F; poses: (G, 4, 4) grasp frames in F; centres, halves: (G, B, 3)
    boxes in each grasp frame.  Returns (G,) bool.  float32, one batched matmul for the
    (G, 3, P) local coordinates, then three comparisons per box on contiguous (G, P) slabs.
    """
    G, P = len(poses), len(points)
    if G == 0 or P == 0:
        return np.zeros(G, dtype=bool)
    Rt = np.transpose(poses[:, :3, :3], (0, 2, 1)).astype(np.float32)  # (G, 3, 3) grasp <- F
    t = poses[:, :3, 3].astype(np.float32)
    local = Rt @ np.asarray(points, dtype=np.float32).T[None] - (Rt @ t[:, :, None])  # (G,3,P)
    c = centres.astype(np.float32)
    h = halves.astype(np.float32)
    hit = np.zeros(G, dtype=bool)
    for b in range(centres.shape[1]):  # B boxes: a loop over boxes, not points
        inside = np.abs(local[:, 0] - c[:, b, 0:1]) <= h[:, b, 0:1]  # (G, P)
        inside &= np.abs(local[:, 1] - c[:, b, 1:2]) <= h[:, b, 1:2]
        inside &= np.abs(local[:, 2] - c[:, b, 2:3]) <= h[:, b, 2:3]
        hit |= inside.any(axis=1)
    return hit


def box_corners(poses: np.ndarray, centres: np.ndarray, halves: np.ndarray) -> np.ndarray:
    """Corners of every box of every grasp in frame F: (G, B*8, 3)."""
    local = centres[:, :, None, :] + halves[:, :, None, :] * _CORNERS[None, None]  # (G,B,8,3)
    local = local.reshape(local.shape[0], -1, 3)
    R = poses[:, :3, :3]
    t = poses[:, :3, 3]
    return np.einsum("gij,gcj->gci", R, local) + t[:, None, :]


def below_plane(
    poses: np.ndarray,
    centres: np.ndarray,
    halves: np.ndarray,
    plane: tuple[np.ndarray, float],
    tol: float = 0.0,
) -> np.ndarray:
    """(G,) bool: some box corner lies more than ``tol`` below the plane n·p + d = 0 (n up)."""
    n, d = plane
    corners = box_corners(poses, centres, halves)  # (G, C, 3)
    return np.any(corners @ np.asarray(n, dtype=np.float64) + float(d) < -tol, axis=1)
