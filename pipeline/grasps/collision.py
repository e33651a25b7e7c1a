"""Points-in-oriented-boxes tests for the hand's collision boxes, shared by grasp detectors.

A grasp is a 4x4 pose ``T`` (grasp frame in some frame F, convention of
:mod:`pipeline.grasps.gripper`); its boxes are :func:`gripper.hand_boxes` in the grasp frame.
Everything here is vectorised over grasps and points: a detector calls it once per detection.
"""

from __future__ import annotations

import numba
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
    (G, 3, P) local coordinates (numpy), then a compiled loop that stops at each grasp's first
    chunk of points with one inside a box.  Its comparisons are
    :func:`points_in_boxes_reference`'s, in float32, so the answer is the same
    (``test_points_in_boxes_matches_numpy_reference``).
    """
    G, P = len(poses), len(points)
    if G == 0 or P == 0:
        return np.zeros(G, dtype=bool)
    Rt = np.transpose(poses[:, :3, :3], (0, 2, 1)).astype(np.float32)  # (G, 3, 3) grasp <- F
    t = poses[:, :3, 3].astype(np.float32)
    local = Rt @ np.asarray(points, dtype=np.float32).T[None] - (Rt @ t[:, :, None])  # (G,3,P)
    hit = np.empty(G, dtype=bool)
    _any_inside_kernel(
        np.ascontiguousarray(local, dtype=np.float32),
        np.ascontiguousarray(centres, dtype=np.float32),
        np.ascontiguousarray(halves, dtype=np.float32),
        hit,
    )
    return hit


def points_in_boxes_reference(
    points: np.ndarray, poses: np.ndarray, centres: np.ndarray, halves: np.ndarray
) -> np.ndarray:
    """numpy specification of :func:`points_in_boxes` (tests only): the same float32 local
    coordinates, then three comparisons per box on (G, P) slabs."""
    G, P = len(poses), len(points)
    if G == 0 or P == 0:
        return np.zeros(G, dtype=bool)
    Rt = np.transpose(poses[:, :3, :3], (0, 2, 1)).astype(np.float32)
    t = poses[:, :3, 3].astype(np.float32)
    local = Rt @ np.asarray(points, dtype=np.float32).T[None] - (Rt @ t[:, :, None])
    c = centres.astype(np.float32)
    h = halves.astype(np.float32)
    hit = np.zeros(G, dtype=bool)
    for b in range(centres.shape[1]):
        inside = np.abs(local[:, 0] - c[:, b, 0:1]) <= h[:, b, 0:1]  # (G, P)
        inside &= np.abs(local[:, 1] - c[:, b, 1:2]) <= h[:, b, 1:2]
        inside &= np.abs(local[:, 2] - c[:, b, 2:3]) <= h[:, b, 2:3]
        hit |= inside.any(axis=1)
    return hit


CHUNK = 64  # points tested per branch-free (vectorisable) inner loop before the early exit


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _any_inside_kernel(local, c, h, out):  # pragma: no cover (compiled)
    """local (G, 3, P) float32; boxes (G, B, 3) float32 -> out (G,) any point in any box.
    float32 throughout, as numpy computes it; a grasp stops at the first CHUNK of points with
    one inside a box."""
    P = local.shape[2]
    for g in range(local.shape[0]):
        hit = False
        for b in range(c.shape[1]):
            c0, c1, c2 = c[g, b, 0], c[g, b, 1], c[g, b, 2]
            h0, h1, h2 = h[g, b, 0], h[g, b, 1], h[g, b, 2]
            p0 = 0
            while p0 < P and not hit:
                p1 = min(P, p0 + CHUNK)
                for p in range(p0, p1):
                    hit |= (
                        (abs(local[g, 0, p] - c0) <= h0)
                        & (abs(local[g, 1, p] - c1) <= h1)
                        & (abs(local[g, 2, p] - c2) <= h2)
                    )
                p0 = p1
            if hit:
                break
        out[g] = hit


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
