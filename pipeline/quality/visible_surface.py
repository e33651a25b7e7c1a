"""Built-in view quality ``visible_surface``: the fraction of the object's surface a view sees.

``scoring.surface_points`` (>= 2000) points are sampled uniformly (area-weighted, fixed seed)
on the mesh (``attrs['mesh']`` under ``mesh_root``, scaled by ``attrs['scale']``, centred at its
bounding-box centre: the object frame), moved into the camera frame through ``obj_pose`` and
``cam_pose`` and projected with the intrinsics.  A sample counts as seen when it lands in the
image within ``scoring.visible_tol_m`` (+ a footprint allowance, below) of the depth rendered at
its pixel.  The render stage stores no depth image, so the depth is rebuilt as a z-buffer of the
view's object points (nearest z per pixel block).  Deterministic: every repeat is the same.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from pipeline.config import ScoringConfig
from pipeline.errors import MvpError
from pipeline.geometry import quat_to_matrix
from pipeline.quality import StoredView


@functools.lru_cache(maxsize=8)
def surface_samples(mesh_path: str, scale: float, n: int) -> np.ndarray:
    """(n, 3) float64 area-uniform surface points of a mesh, object frame, metres.

    Open3D reads the mesh; numpy samples it with a generator seeded from the path, so the
    samples are the same in every process and for every view.
    """
    import open3d as o3d

    path = Path(mesh_path)
    if not path.is_file():
        raise MvpError(
            f"visible_surface: mesh {path} not found; pass --mesh-root pointing at the catalog "
            "root the render stage used"
        )
    mesh = o3d.io.read_triangle_mesh(str(path))
    v = np.asarray(mesh.vertices, dtype=np.float64) * scale
    f = np.asarray(mesh.triangles, dtype=np.int64)
    if len(v) == 0 or len(f) == 0:
        raise MvpError(f"visible_surface: mesh {path} has no triangles")
    v = v - (v.min(axis=0) + v.max(axis=0)) / 2  # object frame origin = bbox centre
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if area.sum() <= 0:
        raise MvpError(f"visible_surface: mesh {path} has zero surface area")
    seed = int.from_bytes(hashlib.sha256(path.name.encode()).digest()[:4], "little")
    rng = np.random.default_rng(seed)
    tri = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return w[:, :1] * a[tri] + w[:, 1:2] * b[tri] + w[:, 2:] * c[tri]


def visible_fraction(
    surface_cam: np.ndarray,
    obj_points: np.ndarray,
    intrinsics: tuple[float, float, float, float, int, int],
    tol_m: float,
) -> float:
    """Share of surface points (S, 3, camera frame) the object cloud (N, 3) shows.

    The rendered depth at a sample's pixel is read from the nearest observed object pixel
    (a nearest-neighbour z-buffer: robust to a randomly subsampled cloud), searched within 1.5x
    the cloud's 75th-percentile pixel spacing.  A sample is seen when it is in the image and no
    more than ``tol_m`` + 3 x (pixel offset x z / fx) behind that depth: the second term lets a
    face slanted up to ~70 deg change depth across the offset without reading as hidden.
    """
    fx, fy, cx, cy, W, H = intrinsics
    if len(obj_points) == 0:
        return 0.0
    z = obj_points[:, 2].astype(np.float64)
    uv = np.stack([fx * obj_points[:, 0] / z + cx, fy * obj_points[:, 1] / z + cy], axis=1)
    tree = cKDTree(uv)
    spacing = np.percentile(tree.query(uv, k=2)[0][:, 1], 75) if len(uv) > 1 else 1.0
    radius = max(1.0, 1.5 * float(spacing))
    sz = surface_cam[:, 2]
    front = sz > 1e-6
    zs = np.where(front, sz, 1.0)
    suv = np.stack([fx * surface_cam[:, 0] / zs + cx, fy * surface_cam[:, 1] / zs + cy], axis=1)
    inside = front & (suv[:, 0] >= -0.5) & (suv[:, 0] < W - 0.5)
    inside &= (suv[:, 1] >= -0.5) & (suv[:, 1] < H - 0.5)
    dist, j = tree.query(suv, distance_upper_bound=radius)
    hit = inside & np.isfinite(dist)
    j = np.where(hit, j, 0)
    allow = tol_m + 3.0 * np.where(hit, dist, 0.0) * sz / fx
    return float(np.mean(hit & (sz <= z[j] + allow)))


def visible_surface_quality(
    view: StoredView, rng: np.random.Generator, cfg: ScoringConfig
) -> np.ndarray:
    """(cfg.repeats,) the visible surface fraction in [0, 1], the same for every repeat."""
    if len(view.obj_points) == 0:
        return np.zeros(cfg.repeats)
    if view.mesh_root is None:
        raise MvpError("scoring.quality='visible_surface' needs the meshes: pass --mesh-root")
    for key in ("mesh", "scale", "obj_pose"):
        if key not in view.attrs:
            raise MvpError(
                f"data/views/{view.object_id}: attribute {key!r} missing; re-run `mvp render`"
            )
    pts = surface_samples(
        str(Path(view.mesh_root) / view.attrs["mesh"]),
        float(view.attrs["scale"]),
        cfg.surface_points,
    )
    obj_pose = np.asarray(view.attrs["obj_pose"], dtype=np.float64)
    world = pts @ quat_to_matrix(obj_pose[3:]).T + obj_pose[:3]
    cam = (world - view.cam_pose[:3]) @ view.cam_rotation()
    frac = visible_fraction(cam, view.obj_points, view.intrinsics(), cfg.visible_tol_m)
    return np.full(cfg.repeats, frac)
