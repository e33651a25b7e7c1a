"""The object catalog: which meshes, at what scale, split into similar and novel.

Default (``objects.mesh_dir`` pointing at pybullet's folder, the shipped params, or null): the
1000 meshes bundled in the ``pybullet`` wheel (``pybullet_data/random_urdfs``),
each scaled so its largest bounding-box extent is ``objects.default_extent_m`` and kept when its
smallest extent is below ``objects.max_grasp_width_m`` (something the 8 cm Franka Hand can close
on), taken in numeric order until ``n_similar + n_novel`` are found.  Bring-your-own:
``objects.mesh_dir`` (a folder of .obj/.stl) scaled uniformly by ``objects.mesh_scale``, all
meshes used, split in the same 65:18 proportion.

Collision geometry is the mesh's **convex hull** (MuJoCo collides meshes through their hull
anyway), and the hull is also what we render, so depth and physics agree (docs/findings.md: grasps
aimed into concavities that physics fills fail).  A convex decomposition (CoACD) would keep
concavities but costs a new dependency and seconds per object; the random_urdfs blobs are
mostly convex-ish, so the hull is the better trade here.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.config import ObjectsConfig, resolve_path
from pipeline.errors import MvpError

MESH_SUFFIXES = (".obj", ".stl")
MIN_SIZE_M = 0.01
MAX_SIZE_M = 0.50


@dataclass(frozen=True)
class CatalogObject:
    """One object: hull geometry in its own frame (origin = bbox centre after scaling)."""

    object_id: str
    name: str
    mesh_path: Path
    mesh_rel: str  # path relative to the catalog root (stored in artifacts; no host paths)
    scale: float
    group: str  # "similar" | "novel"
    hull_vertices: np.ndarray  # (V, 3) f8, object frame, metres
    hull_faces: np.ndarray  # (F, 3) i4
    extent: np.ndarray  # (3,) bbox extent, metres
    volume_m3: float
    mass_kg: float
    friction: float
    rest_quat: np.ndarray  # (4,) w-x-y-z: the chosen stable resting orientation (upright)
    rest_height: float  # height of the hull resting in that orientation, metres


def default_mesh_root() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "random_urdfs"


def is_default_layout(root: Path) -> bool:
    """pybullet's random_urdfs layout: one folder per object holding NNN.obj and NNN.urdf."""
    return root.name == "random_urdfs" and any(root.glob("*/*.urdf"))


def mesh_root(cfg: ObjectsConfig, repo_root: Path | str = ".") -> Path:
    if cfg.mesh_dir is None:
        return default_mesh_root()
    root = resolve_path(cfg.mesh_dir, repo_root)
    if not root.is_dir():
        raise MvpError(
            f"objects.mesh_dir: {root} is not a folder; give a folder of .obj/.stl meshes "
            "(relative to the repo root or absolute), or null for the default catalog"
        )
    return root


def list_meshes(cfg: ObjectsConfig, root: Path) -> list[Path]:
    if is_default_layout(root):
        return sorted(root.glob("*/*.obj"), key=lambda p: p.stem)
    files = sorted(p for p in root.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise MvpError(f"objects.mesh_dir: {root} holds no .obj or .stl files")
    return files


def load_vertices(path: Path) -> np.ndarray:
    """(V, 3) vertices of a mesh file; :class:`MvpError` if missing, empty or unparsable."""
    if not path.is_file():
        raise MvpError(f"mesh {path}: file not found")
    if path.stat().st_size == 0:
        raise MvpError(f"mesh {path}: file is empty; replace or remove it")
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(path), print_progress=False)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if v.size == 0 or len(mesh.triangles) == 0 or not np.all(np.isfinite(v)):
        raise MvpError(f"mesh {path}: no readable triangles (unparsable or empty mesh)")
    return v


def _hull(points: np.ndarray, path: Path) -> tuple[np.ndarray, np.ndarray, float]:
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        raise MvpError(
            f"mesh {path}: zero volume (flat or degenerate); it cannot be grasped"
        ) from None
    if hull.volume < 1e-9:
        raise MvpError(f"mesh {path}: zero volume (flat or degenerate); it cannot be grasped")
    used = np.unique(hull.simplices)
    remap = -np.ones(len(points), dtype=np.int64)
    remap[used] = np.arange(len(used))
    faces = remap[hull.simplices].astype(np.int32)
    verts = points[used]
    # orient faces outward (qhull's simplices are unordered)
    centre = verts.mean(axis=0)
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), a - centre) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return verts, faces, float(hull.volume)


def _rest_on(verts: np.ndarray, com: np.ndarray, normal: np.ndarray, min_margin: float):
    """The hull resting on the facet plane of outward ``normal`` (unnormalised): ``(key, unit
    normal, height)``, or None when the plane touches fewer than three vertices or its support
    polygon is degenerate.  ``key`` orders the candidates of :func:`stable_rest`:
    ``(stable, height)`` for a stable facet (``margin >= min_margin``), ``(False, margin)``
    otherwise, so any stable facet beats every unstable one."""
    from scipy.spatial import ConvexHull, QhullError

    normal = normal / np.linalg.norm(normal)
    d = verts @ normal
    on = verts[d > d.max() - 1e-4]  # support polygon's vertices
    if len(on) < 3:
        return None
    # 2-D frame in the plane
    u = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    poly = np.stack([on @ u, on @ v], axis=1)
    try:
        h2 = ConvexHull(poly)
    except (QhullError, ValueError):
        return None
    pc = np.array([com @ u, com @ v])
    # signed distances to each edge line (positive inside)
    margin = float(np.min(-(h2.equations[:, :2] @ pc + h2.equations[:, 2])))
    height = float(d.max() - d.min())
    key = (margin >= min_margin, height if margin >= min_margin else margin)
    return key, normal, height


# The vectorised heights and projections of `_plane_bounds` differ from `_rest_on`'s by
# rounding, ~1e-16 m; this slack keeps every bound on the safe side.
_SLACK_M = 1e-9


def _plane_bounds(verts: np.ndarray, com: np.ndarray, normals: np.ndarray):
    """For every plane of :func:`stable_rest` at once: the hull's height on it and an upper
    bound on its margin (both to rounding).  The ball of radius ``margin`` about a projected
    centroid with a positive margin lies in the support polygon, hence in its bounding box in
    any in-plane axes: the margin is at most the centroid's room to that box's sides, and at
    most 0 when there is no room.  A plane whose bound is below ``min_margin`` is unstable, and
    one whose bound is below the best margin found cannot beat it; :func:`_rest_on` need not
    build either's polygon hull."""
    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    d = verts @ unit.T  # (V, N)
    top = d.max(axis=0)
    height = top - d.min(axis=0)
    on = d > top - 1e-4 - _SLACK_M  # a superset of each support polygon's vertices
    helper = np.where(np.abs(unit[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(unit, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(unit, u)
    room = np.full(len(normals), np.inf)
    for axis in (u, w):
        x = verts @ axis.T  # (V, N)
        c = axis @ com
        room = np.minimum(room, c - np.where(on, x, np.inf).min(axis=0))
        room = np.minimum(room, np.where(on, x, -np.inf).max(axis=0) - c)
    return height, np.maximum(room, 0.0) + _SLACK_M


def _planes(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hull's facet planes (coplanar triangles merged: normals rounded to 1e-3, in
    ``np.unique`` order, unnormalised) and its vertex centroid."""
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.unique(np.round(n, 3), axis=0), verts.mean(axis=0)


def _rest_pose(verts: np.ndarray, best) -> tuple[np.ndarray, float]:
    """(quat w-x-y-z turning the chosen plane's normal to -z, height) of a :func:`_rest_on`
    result; no plane at all: the identity and the hull's z extent."""
    from scipy.spatial.transform import Rotation

    if best is None:
        return np.array([1.0, 0.0, 0.0, 0.0]), float(verts[:, 2].max() - verts[:, 2].min())
    _, normal, height = best
    rot, _ = Rotation.align_vectors([[0.0, 0.0, -1.0]], [normal])
    q = rot.as_quat(scalar_first=True)
    return (q if q[0] >= 0 else -q), height


def stable_rest_exhaustive(verts: np.ndarray, faces: np.ndarray, min_margin: float = 0.004):
    """:func:`stable_rest`'s specification: every plane through :func:`_rest_on`, the largest
    key, the first plane among equal keys.  A support-polygon hull per plane (the default
    catalog's 145 candidate hulls have 18.8k planes); kept for the tests and
    ``benchmarks/catalog.py``."""
    normals, com = _planes(verts, faces)
    best = None
    for normal in normals:
        r = _rest_on(verts, com, normal, min_margin)
        if r is not None and (best is None or r[0] > best[0]):
            best = r
    return _rest_pose(verts, best)


def stable_rest(verts: np.ndarray, faces: np.ndarray, min_margin: float = 0.004):
    """The most upright quasi-static resting pose of a convex hull.

    For every hull facet plane (coplanar triangles merged), the hull rests stably on it when
    the centroid projects inside the support polygon.  Among stable facets whose margin (distance
    of the projected centroid to the polygon's edge) is at least ``min_margin``, the one giving
    the tallest object wins ("resting upright", so side views see a graspable extent); if none
    has that margin, the most stable facet.  Returns (quat w-x-y-z turning the facet normal to
    -z, resting height in metres).

    The answer is :func:`stable_rest_exhaustive`'s: :func:`_rest_on` on every plane, the
    largest key (the first plane, in ``np.unique`` order, among equal keys).  The search visits the planes
    tallest first and stops once no remaining plane can be taller than the best stable one, so
    a hull of a few hundred planes builds a handful of support-polygon hulls instead of one per
    plane; planes that cannot be stable (:func:`_plane_bounds`) are skipped without one.  A hull
    with no stable plane visits its planes in the order of their bound on the margin, and stops
    in the same way (docs/architecture.md, "Stage start-up"; ``tests/test_catalog.py`` compares the two,
    ``benchmarks/catalog.py`` times them).
    """
    normals, com = _planes(verts, faces)
    best, best_i = None, -1

    def visit(i: int) -> None:
        nonlocal best, best_i
        r = _rest_on(verts, com, normals[i], min_margin)
        if r is not None and (best is None or r[0] > best[0] or (r[0] == best[0] and i < best_i)):
            best, best_i = r, i

    height, bound = _plane_bounds(verts, com, normals)
    for i in np.argsort(-height, kind="stable"):
        if best is not None and best[0][0] and height[i] < best[2] - _SLACK_M:
            break  # sorted: no later plane is tall enough to beat the best stable one
        if bound[i] >= min_margin:  # else it cannot be stable
            visit(int(i))
    if best is None or not best[0][0]:  # no stable plane: the most stable of them all
        best, best_i = None, -1
        for i in np.argsort(-bound, kind="stable"):
            if best is not None and bound[i] < best[0][1]:
                break  # sorted: no later plane can have a larger margin
            visit(int(i))
    return _rest_pose(verts, best)


def object_id(path: Path, scale: float) -> str:
    h = hashlib.sha256(path.read_bytes())
    h.update(repr(float(scale)).encode())
    return h.hexdigest()[:12]


def make_object(
    path: Path, rel: str, scale: float, group: str, cfg: ObjectsConfig, check_size: bool = True
) -> CatalogObject:
    v = load_vertices(path) * scale
    lo, hi = v.min(axis=0), v.max(axis=0)
    extent = hi - lo
    if check_size and (extent.max() < MIN_SIZE_M or extent.max() > MAX_SIZE_M):
        raise MvpError(
            f"mesh {path}: {extent.max() * 100:.1f} cm across after scaling by {scale:g}; objects "
            f"must be {MIN_SIZE_M * 100:.0f}-{MAX_SIZE_M * 100:.0f} cm: fix objects.mesh_scale"
        )
    verts, faces, volume = _hull(v - (lo + hi) / 2, path)
    rest_q, rest_h = stable_rest(verts, faces)
    lo_m, hi_m = cfg.mass_range_kg
    mass = float(np.clip(volume * cfg.density_kg_m3, lo_m, hi_m))
    return CatalogObject(
        object_id=object_id(path, scale),
        name=path.stem,
        mesh_path=path,
        mesh_rel=rel,
        scale=float(scale),
        group=group,
        hull_vertices=verts,
        hull_faces=faces,
        extent=extent,
        volume_m3=volume,
        mass_kg=mass,
        friction=cfg.friction,
        rest_quat=rest_q,
        rest_height=rest_h,
    )


def resting_extent(obj: CatalogObject) -> np.ndarray:
    """(3,) world-axis extent of the hull in its resting orientation (x, y horizontal)."""
    from scipy.spatial.transform import Rotation

    v = Rotation.from_quat(obj.rest_quat, scalar_first=True).apply(obj.hull_vertices)
    return v.max(axis=0) - v.min(axis=0)


def split_counts(n: int, cfg: ObjectsConfig) -> tuple[int, int]:
    """Similar/novel counts for ``n`` user meshes in the 65:18 proportion, >= 1 similar."""
    total = cfg.n_similar + cfg.n_novel
    n_sim = max(1, int(round(n * cfg.n_similar / total)))
    return n_sim, n - n_sim


def build_catalog(cfg: ObjectsConfig, repo_root: Path | str = ".") -> list[CatalogObject]:
    """The ordered catalog, similar objects first.  Deterministic: no randomness, sorted files.

    Memoised per process (every stage and worker asks for it; building the default one reads
    and analyses ~200 meshes)."""
    return list(_build_catalog(cfg, str(Path(repo_root).resolve())))


@functools.lru_cache(maxsize=4)
def _build_catalog(cfg: ObjectsConfig, repo_root: str) -> tuple[CatalogObject, ...]:
    return tuple(_build_catalog_uncached(cfg, repo_root))


def _build_catalog_uncached(cfg: ObjectsConfig, repo_root: str) -> list[CatalogObject]:
    root = mesh_root(cfg, repo_root)
    files = list_meshes(cfg, root)
    if not is_default_layout(root):
        n_sim, _ = split_counts(len(files), cfg)
        return [
            make_object(p, p.name, cfg.mesh_scale, "similar" if i < n_sim else "novel", cfg)
            for i, p in enumerate(files)
        ]
    want = cfg.n_similar + cfg.n_novel
    out: list[CatalogObject] = []
    for p in files:
        try:
            v = load_vertices(p)
        except MvpError:
            continue  # a few bundled meshes hold no triangles (e.g. 168.obj): not candidates
        ext = v.max(axis=0) - v.min(axis=0)
        scale = cfg.default_extent_m / float(ext.max())
        if ext.min() * scale >= cfg.max_grasp_width_m:
            continue
        group = "similar" if len(out) < cfg.n_similar else "novel"
        obj = make_object(p, f"{p.parent.name}/{p.name}", scale, group, cfg)
        if obj.rest_height < cfg.min_height_m:
            continue  # lies flat whichever way it rests: no side view can grasp it
        if resting_extent(obj)[:2].min() >= cfg.max_grasp_width_m:
            continue  # standing, too wide every horizontal way for the hand
        out.append(obj)
        if len(out) == want:
            break
    if len(out) < want:
        raise MvpError(
            f"objects: only {len(out)} default meshes pass the size filter; lower "
            "objects.n_similar/n_novel or raise objects.max_grasp_width_m"
        )
    return out


def folder_catalog(
    folder: str, cfg: ObjectsConfig, group: str, key: str, repo_root: Path | str = "."
) -> list[CatalogObject]:
    """Every .obj/.stl mesh of ``folder`` (relative to the repo root or absolute), scaled by
    ``objects.mesh_scale``, as objects of ``group``, sorted by file name.  A bad folder or mesh
    raises the same :class:`MvpError` as the catalog's, prefixed with the params ``key`` that
    named the folder (e.g. ``evaluate.novel_mesh_dir``)."""
    root = resolve_path(folder, repo_root)
    if not root.is_dir():
        raise MvpError(
            f"{key}: {root} is not a folder; give a folder of .obj/.stl meshes (relative to the "
            "repo root or absolute), or null"
        )
    files = sorted(p for p in root.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise MvpError(f"{key}: {root} holds no .obj or .stl files")
    try:
        return [make_object(p, p.name, cfg.mesh_scale, group, cfg) for p in files]
    except MvpError as err:
        raise MvpError(f"{key}: {err}") from None
