"""Frames, quaternions and the paper's label equations.

Conventions (docs/architecture.md): world z-up; quaternions (w, x, y, z) scalar first; camera poses are
the OpenCV camera frame (x right, y down, z forward) expressed in the world.  MuJoCo cameras look
along -z with y up: ``R_cv = R_mj @ diag(1, -1, -1)``, converted only here.
"""

from __future__ import annotations

import threading

import numpy as np
from scipy.spatial.transform import Rotation

WORLD_UP = np.array([0.0, 0.0, 1.0])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """q: (..., 4) w-x-y-z -> (..., 3, 3) rotation matrices."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64), scalar_first=True).as_matrix()


def object_in_camera(cam_pose: np.ndarray, obj_pose: np.ndarray) -> np.ndarray:
    """(..., 7) world camera and object poses -> (..., 9): the object's position in the camera
    frame and the first two columns of its rotation there (the privileged ceiling's input,
    ``model.privileged_pose``; the inverse of the camera's pose in the object frame)."""
    cam = np.asarray(cam_pose, dtype=np.float64)
    obj = np.asarray(obj_pose, dtype=np.float64)
    Rc = quat_to_matrix(cam[..., 3:])  # (..., 3, 3) camera -> world
    Rc_t = np.swapaxes(Rc, -1, -2)
    p = (Rc_t @ (obj[..., :3] - cam[..., :3])[..., None])[..., 0]  # (..., 3)
    R_rel = Rc_t @ quat_to_matrix(obj[..., 3:])  # (..., 3, 3) object -> camera
    return np.concatenate([p, R_rel[..., :, 0], R_rel[..., :, 1]], axis=-1)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """R: (..., 3, 3) -> (..., 4) w-x-y-z with w >= 0 (canonical sign)."""
    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat(scalar_first=True)
    return canonical_quat(q)


def canonical_quat(q: np.ndarray) -> np.ndarray:
    """Pick the sign of q (same rotation as -q) with w >= 0."""
    q = np.asarray(q, dtype=np.float64)
    sign = np.where(q[..., :1] < 0, -1.0, 1.0)
    return q * sign


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b, w-x-y-z."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between rotations a and b; q and -q are the same rotation."""
    d = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = WORLD_UP) -> np.ndarray:
    """OpenCV camera rotation (world <- camera) at ``eye`` looking at ``target`` with no roll.

    The camera x axis is horizontal and the image y axis points toward world -z.  Raises for a
    view straight up or down, where "no roll" is undefined (admissible views never are).
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(z, up)
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    if np.any(n < 1e-6):
        raise ValueError("look_at: viewing direction is vertical; no-roll orientation undefined")
    x = x / n
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def table_plane(cam_pose: np.ndarray, table_z: float) -> tuple[np.ndarray, float]:
    """The world plane z = ``table_z`` (metres) in the camera frame of ``cam_pose``.

    cam_pose: (7,) OpenCV camera pose in the world, xyz (m) + quaternion w-x-y-z.
    Returns (n, d): the (3,) unit normal pointing up (away from the table) and the offset d (m),
    camera frame, so that the plane is {p : n . p + d = 0} and n . p + d > 0 above it (the form
    the grasp detectors' ``table`` argument takes).
    """
    cam_pose = np.asarray(cam_pose, dtype=np.float64)
    R = quat_to_matrix(cam_pose[3:])
    n = R.T @ WORLD_UP
    p = R.T @ (np.array([0.0, 0.0, float(table_z)]) - cam_pose[:3])
    return n, float(-n @ p)


def cv_to_mujoco_quat(q_cv: np.ndarray) -> np.ndarray:
    """OpenCV camera orientation -> MuJoCo camera orientation (looks along -z, y up).

    R_mj = R_cv @ diag(1, -1, -1), i.e. q_cv * (0, 1, 0, 0): (w, x, y, z) -> (-x, w, z, -y),
    sign-canonicalised (w >= 0) as :func:`matrix_to_quat` returns.
    """
    w, x, y, z = np.asarray(q_cv, dtype=np.float64)
    q = np.array([-x, w, z, -y]) / np.sqrt(w * w + x * x + y * y + z * z)
    return -q if q[0] < 0 else q


def target_orientation(t_best: np.ndarray, t_obj: np.ndarray) -> np.ndarray:
    """q_target: looking from t_best at the object centre with no roll (w-x-y-z)."""
    return matrix_to_quat(look_at(t_best, t_obj))


def best_position(t_obj: np.ndarray, q_obj: np.ndarray, p_cam_obj: np.ndarray) -> np.ndarray:
    """Paper Eq. 1: t_best = t_obj + R(q_obj) p_cam^obj."""
    return np.asarray(t_obj, dtype=np.float64) + quat_to_matrix(q_obj) @ np.asarray(p_cam_obj)


def delta_pose(
    t_cam: np.ndarray, q_cam: np.ndarray, t_best: np.ndarray, q_target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Paper Eq. 2: Δt = R(q_cam)ᵀ (t_best − t_cam), Δq = q_cam⁻¹ ⊗ q_target (w >= 0)."""
    R_cam = quat_to_matrix(q_cam)
    dt = R_cam.T @ (np.asarray(t_best, dtype=np.float64) - np.asarray(t_cam, dtype=np.float64))
    dq = canonical_quat(quat_mul(quat_conj(q_cam), q_target))
    return dt, dq / np.linalg.norm(dq)


def apply_delta(
    t_cam: np.ndarray, q_cam: np.ndarray, dt: np.ndarray, dq: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`delta_pose`: the camera pose after the adjustment ΔT."""
    dq = np.asarray(dq, dtype=np.float64)
    dq = dq / np.linalg.norm(dq)
    t_new = np.asarray(t_cam, dtype=np.float64) + quat_to_matrix(q_cam) @ np.asarray(dt)
    q_new = canonical_quat(quat_mul(q_cam, dq))
    return t_new, q_new


def yaw_quat(yaw: float) -> np.ndarray:
    """Rotation about world z by ``yaw`` rad, w-x-y-z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def yawed(pose: np.ndarray, yaw: float) -> np.ndarray:
    """(7,) world ``pose`` turned by ``yaw`` rad about world z about its own position (w >= 0;
    yaw 0 returns it unchanged)."""
    pose = np.asarray(pose, dtype=np.float64)
    if yaw == 0.0:
        return pose.copy()
    q = canonical_quat(quat_mul(yaw_quat(yaw), pose[3:]))
    return np.concatenate([pose[:3], q / np.linalg.norm(q)])


def relative_yaw(q: np.ndarray, q_ref: np.ndarray) -> float:
    """The turn about world z (rad, in (-pi, pi]) that takes orientation ``q_ref`` nearest to
    ``q`` (w-x-y-z): exact when ``q = yaw_quat(psi) ⊗ q_ref``, the z-part otherwise."""
    M = (
        quat_to_matrix(np.asarray(q, dtype=np.float64))
        @ quat_to_matrix(np.asarray(q_ref, dtype=np.float64)).T
    )
    return float(np.arctan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1]))


def transform_points(points: np.ndarray, t: np.ndarray, R: np.ndarray) -> np.ndarray:
    """points (N, 3) in frame A -> frame B given the pose (t, R) of A in B."""
    return np.asarray(points) @ np.asarray(R).T + np.asarray(t)


_FIRST = threading.local()  # per thread: the reusable first-index table of voxelise()
DENSE_CELLS_MAX = 1 << 24  # cells of the reusable first-index table (128 MB of int64 at most)


def voxelise(points: np.ndarray, voxel: float) -> np.ndarray:
    """First point of each occupied ``voxel``-metre cell, in input order (deterministic).

    Cells are ``floor(points / voxel)``.  A point whose predecessor shares its cell is never the
    cell's first, so only the starts of runs go on (pixel-ordered clouds, as render's, keep about
    one point in three); their first per cell is the one whose index survives a minimum over the
    cell in a reusable lookup table of which only the touched entries are reset: O(n), no sort
    and no scan of the table (render's scene clouds and the antipodal detector call this per
    view).  Bounding boxes beyond ``DENSE_CELLS_MAX`` cells sort instead.
    """
    if len(points) == 0:
        return points
    n = len(points)
    # per-axis keys on 1-D arrays (reductions over axis 0 of (n, 3) were 10x slower)
    k = [np.floor(points[:, a] / voxel).astype(np.int64) for a in range(3)]
    lo = [int(c.min()) for c in k]
    span = [int(c.max()) - m + 1 for c, m in zip(k, lo, strict=True)]
    # one int64 per voxel: a 1-D key is ~4x faster than np.unique(axis=0) on rows
    flat = ((k[0] - lo[0]) * span[1] + (k[1] - lo[1])) * span[2] + (k[2] - lo[2])
    cells = span[0] * span[1] * span[2]
    if cells > DENSE_CELLS_MAX:
        _, first = np.unique(flat, return_index=True)
        return points[np.sort(first)]
    cand = np.flatnonzero(np.concatenate(([True], flat[1:] != flat[:-1])))  # run starts
    fc = flat[cand]
    table = getattr(_FIRST, "table", None)
    if table is None or len(table) < cells:
        table = _FIRST.table = np.empty(cells, dtype=np.int64)
    table[fc] = n
    np.minimum.at(table, fc, cand)
    return points[cand[table[fc] == cand]]
