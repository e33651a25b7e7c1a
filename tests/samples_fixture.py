"""Fixture factory: a small synthetic ``samples.zarr`` in the exact layout of ``schema.py``.

Objects are boxes of a few shape types; each type has its own optimum p_cam^obj (object frame),
so the label depends on what the cloud looks like.  Poses follow the project's conventions
(docs/architecture.md): object yawed about world z, camera on the admissible sphere looking at the
object with no roll, labels from paper Eq. 1-2 via ``pipeline.geometry``, inputs through
``pipeline.inference.preprocess_observation`` exactly as the samples stage does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import zarr

from pipeline import geometry
from pipeline.dataset.preprocess import preprocess_observation

INTRINSICS = (110.0, 110.0, 64.0, 48.0, 128, 96)  # fx fy cx cy width height
# (half extents m, optimum azimuth deg, optimum elevation deg): one row per object type
BOX_TYPES = (
    ((0.040, 0.020, 0.020), -35.0, 40.0),
    ((0.020, 0.020, 0.050), 0.0, 10.0),
    ((0.035, 0.035, 0.015), 35.0, 30.0),
    ((0.015, 0.030, 0.035), 15.0, 20.0),
)
OPT_DISTANCE = 0.40
OBJ_CENTRE = np.array([0.0, 0.0, 0.45])


def _sphere(az_deg: float, el_deg: float, d: float) -> np.ndarray:
    """Azimuth 0 = toward -y (out of the compartment opening), elevation 0 = horizontal."""
    az, el = np.radians(az_deg), np.radians(el_deg)
    return d * np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])


def _box_surface(
    half: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """n points uniformly on the box faces (object frame) and their outward normals."""
    areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]]).repeat(2)
    face = rng.choice(6, size=n, p=areas / areas.sum())
    axis, sign = face // 2, np.where(face % 2, 1.0, -1.0)
    pts = rng.uniform(-1, 1, size=(n, 3)) * half
    pts[np.arange(n), axis] = sign * half[axis]
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = sign
    return pts, normals


def make_sample(rng: np.random.Generator, n_points: int, mask_size: int) -> dict[str, np.ndarray]:
    kind = int(rng.integers(len(BOX_TYPES)))
    half_base, az_opt, el_opt = BOX_TYPES[kind]
    half = np.array(half_base) * rng.uniform(0.9, 1.1)
    p_cam_obj = _sphere(az_opt, el_opt, OPT_DISTANCE)
    t_obj = OBJ_CENTRE + np.array([*rng.uniform(-0.03, 0.03, 2), 0.0])
    q_obj = geometry.yaw_quat(np.radians(rng.uniform(-30, 30)))
    R_obj = geometry.quat_to_matrix(q_obj)
    eye = t_obj + _sphere(rng.uniform(-60, 60), rng.uniform(0, 45), rng.uniform(0.35, 0.6))
    R_cam = geometry.look_at(eye, t_obj + rng.uniform(-0.01, 0.01, 3))
    q_cam = geometry.matrix_to_quat(R_cam)

    pts_o, nrm_o = _box_surface(half, 3000, rng)
    pts_w = geometry.transform_points(pts_o, t_obj, R_obj)
    visible = np.sum((nrm_o @ R_obj.T) * (eye - pts_w), axis=1) > 0
    pts_c = (pts_w[visible] - eye) @ R_cam  # world -> camera: R_camᵀ (p - t)
    fx, fy, cx, cy, W, H = INTRINSICS
    u = np.round(fx * pts_c[:, 0] / pts_c[:, 2] + cx).astype(int)
    v = np.round(fy * pts_c[:, 1] / pts_c[:, 2] + cy).astype(int)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    mask = np.zeros((H, W), dtype=bool)
    mask[v[inside], u[inside]] = True
    mask_m, points = preprocess_observation(mask, pts_c[inside], n_points, mask_size, rng, 0.2)

    t_best = geometry.best_position(t_obj, q_obj, p_cam_obj)
    q_target = geometry.target_orientation(t_best, t_obj)
    dt, dq = geometry.delta_pose(eye, q_cam, t_best, q_target)
    return {
        "mask": mask_m,
        "points": points,
        "delta_t": dt.astype(np.float32),
        "delta_q": dq.astype(np.float32),
        "cam_pose": np.concatenate([eye, q_cam]),
        "obj_pose": np.concatenate([t_obj, q_obj]),
        "p_cam_obj": p_cam_obj,
        "object_index": np.int32(kind),
    }


DTYPES = {
    "mask": "uint8",
    "points": "float32",
    "delta_t": "float32",
    "delta_q": "float32",
    "cam_pose": "float64",
    "obj_pose": "float64",
    "p_cam_obj": "float64",
    "object_index": "int32",
    "sample_seed": "int64",
}


def write_synthetic_samples(
    path: Path | str,
    n_train: int,
    n_test: int,
    *,
    n_points: int = 64,
    mask_size: int = 32,
    shard_size: int = 8,
    chunk_size: int = 1,
    seed: int = 0,
) -> Path:
    """Write ``samples.zarr`` with ``n_train`` + ``n_test`` samples; returns the path."""
    path = Path(path)
    root = zarr.open_group(path, mode="w")
    root.attrs.update(
        {
            "n_points": n_points,
            "mask_size": mask_size,
            "object_ids": [f"box{i}" for i in range(len(BOX_TYPES))],
            "intrinsics": list(INTRINSICS),
            "shard_size": shard_size,
        }
    )
    offset = 0
    for split, n in (("train", n_train), ("test", n_test)):
        rows = [
            make_sample(np.random.default_rng([seed, offset + i]), n_points, mask_size)
            for i in range(n)
        ]
        for r, i in zip(rows, range(offset, offset + n), strict=True):
            r["sample_seed"] = np.int64(i)
        offset += n
        grp = root.create_group(split)
        for name, dtype in DTYPES.items():
            data = np.stack([r[name] for r in rows]) if n else np.zeros((0,), dtype)
            shape = data.shape if n else (0,)
            tail = shape[1:]
            arr = grp.create_array(
                name,
                shape=shape,
                dtype=dtype,
                chunks=(chunk_size, *tail),
                shards=(shard_size, *tail),
            )
            if n:
                arr[:] = data
    return path
