"""Weight-free parallel-jaw antipodal grasp detector on one masked, partial, single-view cloud.

Inputs are in the camera frame (OpenCV: x right, y down, z forward; metres; camera at the
origin).  Output grasps follow :mod:`pipeline.grasps.gripper` (x closing, z approach, origin
midway between the pads) and are expressed in the camera frame.

A single view never shows two opposite faces of a convex object, so every candidate reasons
about what it cannot see.  The observation is summarised as three kinds of space, read off a
z-buffer rebuilt from the observed points (object + scene) in angular image coordinates:

* ``FREE``     the ray to the point hits nothing, or hits a surface behind it: seen empty;
* ``SURFACE``  within ``Z_TOL_M`` of the observed depth: an observed surface;
* ``OCCLUDED`` behind the observed surface: unknown, neither free nor full.

Per candidate (contact ``p1`` sampled from the object cloud, outward normal ``n1``):

1. closing axis ``x`` = -n1 tilted at random inside half the friction cone (half-angle
   ``atan(mu)``, ``scoring.friction_mu``); ``q_near = 1 - angle(-n1, x) / atan(mu)``;
2. visible extent ``w_vis`` = the farthest observed object point along ``x`` inside the pad
   cylinder (radius FINGER_WIDTH/2 about the closing line); ``w_vis + 2 CLEARANCE_M`` must fit
   the hand's stroke (MAX_OPENING_M) or the candidate is dropped;
3. far finger: scanning outward from ``w_vis``, the first finger position whose centre is FREE
   bounds the closing region by observed space (the visible silhouette).  With none before the
   stroke ends, the hand opens fully and the far side stays unknown;
4. far contact: observed points at the far end whose normals lie inside the cone score
   ``q_far * support_far``.  Where the ideal far face (normal +x) faces away from the camera it
   *cannot* be seen, so it is unknown rather than bad: ``max(observed, U_FACE)``;
5. per approach angle (``scoring.approach_angles`` about x, centred on the camera's viewing
   direction so the hand travels through seen space): collision of the three hand boxes with the
   object and scene clouds, scene points between the fingers, any box corner below the table
   plane -> score 0; the fraction ``occ`` of finger sample points in OCCLUDED space blends the far
   term toward ``U_SPACE``;
6. centring: gravity turns a grasp about its closing axis, so the score is multiplied by
   ``exp(-(d / sigma)^2)``, d = the closing line's distance to the centre-of-mass estimate
   (:func:`centre_of_mass_estimate`: the seen centroid moved back along the ray), sigma =
   ``scoring.com_sigma_m`` (0 = off).

    score = q_near * support_near * ((1 - occ) * far_face + occ * U_SPACE) * centring   in [0, 1]

so how much of the object's graspable extent the view reveals (a silhouette that bounds the
closing, a far face that is observed, the shape behind the seen centroid) is what lifts a view's
scores: the signal the pipeline learns.  :func:`score_grasps` is the vectorised scorer, :func:`score_grasps_naive` its loop
reference (``tests/test_antipodal.py`` checks they agree).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

from pipeline.config import ScoringConfig
from pipeline.errors import MvpError
from pipeline.geometry import voxelise
from pipeline.grasps import collision, gripper
from pipeline.grasps.types import Grasps

MIN_POINTS = 20  # fewer observed object points: no detection (empty view)
NORMAL_RADIUS_M = 0.012  # Open3D hybrid search radius for normals
NORMAL_MAX_NN = 24
GRAZING_COS = 0.25  # |n . ray| below this: camera-facing sign is ill-posed, use the centroid
PAD_RADIUS_M = gripper.FINGER_WIDTH_M / 2  # contact cylinder about the closing line
FACE_TOL_M = 0.004  # half thickness of a contact face slab
CLEARANCE_M = 0.005  # pad-to-surface clearance on each side when the hand opens
SCAN_STEP_M = 0.004  # step of the far-finger scan along x
Z_TOL_M = 0.005  # z-buffer: within this of the observed depth counts as surface
SUPPORT_FRACTION = 0.6  # full support = this share of a flat face's points under a pad
UNSEEN_COS = 0.1  # ideal far face with x . ray > -this faces away from the camera
EXIT_DEPTH_M = 0.03  # an object surface this close behind the exit point: left through it
U_FACE = 0.6  # far term of a silhouette-bounded closing whose far face cannot be seen
U_SPACE = 0.25  # far term of a closing ending in occluded (unknown) space
TILT_FRACTION = 0.5  # closing axis tilt: up to this share of the friction-cone half angle
KEEP_CONTACTS = 32  # contacts expanded into approach angles (best first-pass scores)
WORK_VOXEL_M = 0.003  # contacts and support are computed on the cloud voxelised to this
COLLISION_VOXEL_M = 0.005  # object collision cloud
SCENE_VOXEL_M = 0.008  # a 12 mm finger cannot cross a plane sampled this densely unseen
SCENE_REACH_M = 0.3  # farther scene points never reach the hand, pre-grasp included
TABLE_TOL_M = 0.002
TABLE_CLEAR_M = 0.003  # fingertips are backed off to this height above the table
MAX_DEPTH_SHIFT_M = gripper.FINGER_DEPTH_M / 2 - 0.005  # keeps the contact on the pads
COM_DEPTH_PER_STD = 0.93  # centre of mass behind the seen centroid, in lateral std (fitted)
APPROACH_SPAN = 3 * np.pi / 8  # approach angles span +-this about the viewing direction

FREE, SURFACE, OCCLUDED = 0, 1, 2


@dataclass(frozen=True)
class ZBuffer:
    """Nearest observed depth per angular cell (u = X/Z, v = Y/Z), camera frame.

    depth: (nu * nv,) float32 metres, ``inf`` where no point fell; cells of ``cell`` radians
    starting at (u0, v0).  Queries outside the grid read FREE (nothing observed there).
    """

    u0: float
    v0: float
    cell: float
    nu: int
    nv: int
    depth: np.ndarray
    object_depth: np.ndarray

    def _lookup(self, q: np.ndarray, table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = np.asarray(q, dtype=np.float32)
        z = q[..., 2]
        zs = np.where(z > 1e-6, z, 1.0)
        iu = np.floor((q[..., 0] / zs - self.u0) / self.cell).astype(np.int64)
        iv = np.floor((q[..., 1] / zs - self.v0) / self.cell).astype(np.int64)
        inside = (z > 1e-6) & (iu >= 0) & (iu < self.nu) & (iv >= 0) & (iv < self.nv)
        flat = np.where(inside, iu * self.nv + iv, 0)
        return z, np.where(inside, table[flat], np.inf)

    def object_behind(self, q: np.ndarray, within: float) -> np.ndarray:
        """(...,) bool: the ray to q meets the object, as the nearest surface, < ``within`` m
        behind q (q sits in front of a visible object face, not beside the silhouette)."""
        z, zc = self._lookup(q, self.depth)
        _, zo = self._lookup(q, self.object_depth)
        return (zo <= zc) & (zo - z < within)

    def classify(self, q: np.ndarray) -> np.ndarray:
        """q: (..., 3) camera-frame points -> (...,) int8 FREE / SURFACE / OCCLUDED."""
        z, zc = self._lookup(q, self.depth)
        out = np.full(z.shape, FREE, dtype=np.int8)
        out[z > zc + Z_TOL_M] = OCCLUDED
        out[np.abs(z - zc) <= Z_TOL_M] = SURFACE
        return out


@dataclass(frozen=True)
class AntipodalInput:
    """One view's clouds prepared for antipodal detection (no randomness: reuse it across
    repeats); built by :func:`prepare` from a view's object and scene clouds.

    points:  (N, 3) float32 object cloud, camera frame, metres
    normals: (N, 3) float32 unit outward normals (oriented toward the camera)
    coll_obj, coll_scene: (P, 3), (Q, 3) float32 voxelised collision clouds, camera frame
    zbuf:    the z-buffer of object + scene points
    table:   (n (3,), d) plane n.p + d = 0, n up, camera frame, or None
    n_ref:   median number of object points within PAD_RADIUS_M of a point (support scale)
    centroid: (3,) the centre-of-mass estimate (:func:`centre_of_mass_estimate`)
    """

    points: np.ndarray
    normals: np.ndarray
    coll_obj: np.ndarray
    coll_scene: np.ndarray
    zbuf: ZBuffer
    table: tuple[np.ndarray, float] | None
    n_ref: float
    centroid: np.ndarray


def _check_cloud(name: str, pts: np.ndarray) -> np.ndarray:
    pts = np.asarray(pts)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MvpError(f"antipodal.detect: {name} must be (N, 3), got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise MvpError(f"antipodal.detect: {name} holds NaN/inf; drop invalid depth pixels first")
    if len(pts) and np.any(pts[:, 2] <= 0):
        raise MvpError(
            f"antipodal.detect: {name} has points at z <= 0; pass camera-frame points "
            "(OpenCV, z forward) with padding rows removed"
        )
    return pts.astype(np.float32)


def estimate_normals(points: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 3) float32 unit normals facing the camera.

    Open3D PCA normals, oriented toward the camera at the origin.  At grazing points (silhouette
    edges, |n . ray| < GRAZING_COS) the camera test is ill-conditioned, so the sign that points
    away from the cloud centroid wins instead (right for the convex-ish objects we grasp).
    """
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(NORMAL_RADIUS_M, NORMAL_MAX_NN))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    n = np.asarray(pc.normals, dtype=np.float64)
    ray = points / np.linalg.norm(points, axis=1, keepdims=True)
    grazing = np.abs(np.sum(n * ray, axis=1)) < GRAZING_COS
    outward = np.sum(n * (points - points.mean(axis=0)), axis=1)
    n[grazing & (outward < 0)] *= -1.0
    return n.astype(np.float32)


def _nn_spacing(uv: np.ndarray, q: float) -> float:
    """The q-th percentile nearest-neighbour distance of (K, 2) points (0 for K < 2)."""
    if len(uv) < 2:
        return 0.0
    return float(np.percentile(nn_distances(uv), q))


def nn_distances(uv: np.ndarray) -> np.ndarray:
    """(K,) float64 distance from each of (K >= 2, 2) points to its nearest other point (0 for
    a duplicate), by a compiled search of a uniform grid: the values of
    :func:`nn_distances_reference` (a k-d tree) bit for bit, about 6x faster on a view's ~2000
    in-reach scene points (``tests/test_antipodal.py``; ``benchmarks/detectors.py``).  A cloud
    with most of its points in one cell of its bounding box (a dense cluster and far outliers)
    costs the square of that cell's count; a rendered view's clouds are spread in the image."""
    uv = np.ascontiguousarray(uv, dtype=np.float64)  # as cKDTree holds its data
    out = np.empty(len(uv))
    _nn_grid_kernel(uv, out)
    return out


def nn_distances_reference(uv: np.ndarray) -> np.ndarray:
    """The specification of :func:`nn_distances`: scipy's k-d tree, second neighbour."""
    d, _ = cKDTree(uv).query(uv, k=2)
    return d[:, 1]


@numba.njit(cache=True, nogil=True)
def _nn_grid_kernel(uv, out):  # pragma: no cover (compiled)
    """Exact nearest-other-point distances of uv (K, 2) float64 into out (K,).

    Points are bucketed into square cells of about one mean spacing; each point scans rings of
    cells around its own, nearest first, and stops once the ring just scanned lies farther
    than its best distance (a point in ring r + 1 is at least r cells away).  A distance is
    sqrt(dx * dx + dy * dy) in float64, as the k-d tree computes it."""
    k = uv.shape[0]
    x0, y0 = uv[:, 0].min(), uv[:, 1].min()
    w = max(uv[:, 0].max() - x0, 1e-12)
    ht = max(uv[:, 1].max() - y0, 1e-12)
    h = max(np.sqrt(w * ht / k), max(w, ht) / k)
    nx, ny = int(w / h) + 1, int(ht / h) + 1
    cell = np.empty(k, dtype=np.int64)
    count = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(k):
        cx = min(int((uv[i, 0] - x0) / h), nx - 1)
        cy = min(int((uv[i, 1] - y0) / h), ny - 1)
        cell[i] = cx * ny + cy
        count[cell[i] + 1] += 1
    start = np.cumsum(count)  # start[c]: first slot of cell c in order
    order = np.empty(k, dtype=np.int64)
    fill = start[:-1].copy()
    for i in range(k):
        order[fill[cell[i]]] = i
        fill[cell[i]] += 1
    for i in range(k):
        cx, cy = cell[i] // ny, cell[i] % ny
        best = np.inf
        r = 0
        while True:
            for gx in range(max(cx - r, 0), min(cx + r, nx - 1) + 1):
                edge = gx == cx - r or gx == cx + r
                step = 1 if edge else 2 * r
                gy = cy - r
                while gy <= cy + r:
                    if 0 <= gy < ny:
                        c = gx * ny + gy
                        for s in range(start[c], start[c + 1]):
                            j = order[s]
                            if j != i:
                                dx = uv[i, 0] - uv[j, 0]
                                dy = uv[i, 1] - uv[j, 1]
                                d = np.sqrt(dx * dx + dy * dy)
                                if d < best:
                                    best = d
                    gy += step
            # every unscanned point is >= r cells away; the margin covers the cells' rounding
            if best + 1e-9 * h < r * h or (r > nx and r > ny):
                break
            r += 1
        out[i] = best


def build_zbuffer(obj: np.ndarray, scene: np.ndarray, margin_m: float = 0.12) -> ZBuffer:
    """Angular z-buffer over the object's image region grown by ``margin_m`` at its depth.

    A randomly subsampled cloud of density rho has 75th-percentile nearest-neighbour spacing
    ~0.7/sqrt(rho); the cell is 1.5x that and each object point fills its 3x3 cells, so a cell
    inside the silhouette stays empty with probability ~exp(-9 rho cell^2) < 1e-4 (a hole would
    read as free space).  The price: the silhouette grows by one cell (~1/sqrt(rho), a few mm;
    conservative, free space next to the object reads as surface).  Sparser voxelised scene
    points are splatted over a square matching their own spacing.
    """
    uv = obj[:, :2] / obj[:, 2:3]
    cell = max(1.5 * _nn_spacing(uv, 75), 1e-4)
    grow = margin_m / float(obj[:, 2].min())
    u0, v0 = uv.min(axis=0) - grow
    u1, v1 = uv.max(axis=0) + grow
    nu = int(np.ceil((u1 - u0) / cell)) + 1
    nv = int(np.ceil((v1 - v0) / cell)) + 1

    def splat(depth: np.ndarray, pts: np.ndarray, radius: int) -> None:
        if len(pts) == 0:
            return
        puv = pts[:, :2] / pts[:, 2:3]
        iu = np.floor((puv[:, 0] - u0) / cell).astype(np.int64)
        iv = np.floor((puv[:, 1] - v0) / cell).astype(np.int64)
        offs = np.arange(-radius, radius + 1)
        du, dv = np.meshgrid(offs, offs, indexing="ij")
        iu = (iu[:, None] + du.ravel()[None]).ravel()
        iv = (iv[:, None] + dv.ravel()[None]).ravel()
        z = np.repeat(pts[:, 2], du.size)
        ok = (iu >= 0) & (iu < nu) & (iv >= 0) & (iv < nv)
        np.minimum.at(depth, iu[ok] * nv + iv[ok], z[ok])  # in place

    object_depth = np.full(nu * nv, np.inf, dtype=np.float32)
    splat(object_depth, obj, 1)
    depth = object_depth.copy()
    if len(scene):
        suv = scene[:, :2] / scene[:, 2:3]
        in_reach = np.all((suv >= (u0, v0)) & (suv <= (u1, v1)), axis=1)
        scene = scene[in_reach]
        radius = int(np.clip(np.round(0.6 * _nn_spacing(suv[in_reach], 50) / cell), 1, 4))
        splat(depth, scene, radius)
    return ZBuffer(float(u0), float(v0), float(cell), nu, nv, depth, object_depth)


def prepare(
    obj_points: np.ndarray,
    scene_points: np.ndarray,
    table: tuple[np.ndarray, float] | None = None,
) -> AntipodalInput | None:
    """Normals, z-buffer and collision clouds of one view; ``None`` if the object is not seen.

    obj_points: (N, 3), scene_points: (M, 3), camera frame, metres, padding rows removed.
    table: plane n.p + d = 0 in the camera frame, n (3,) pointing up, or None.
    """
    obj = _check_cloud("obj_points", obj_points)
    scene = _check_cloud("scene_points", scene_points)
    if table is not None:
        n = np.asarray(table[0], dtype=np.float64)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or not np.isfinite(table[1]):
            raise MvpError("antipodal.detect: table must be (normal (3,), offset) finite values")
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            raise MvpError("antipodal.detect: table normal has zero length")
        table = (n / norm, float(table[1]) / norm)
    if len(obj) < MIN_POINTS:
        return None
    work = voxelise(obj, WORK_VOXEL_M)
    if len(work) < MIN_POINTS // 2:
        return None
    centroid = obj.mean(axis=0)
    near_scene = scene[np.linalg.norm(scene - centroid, axis=1) < SCENE_REACH_M]
    # Support scale: neighbours within a pad radius, median over the working cloud.
    n_ref = np.median(cKDTree(work).query_ball_point(work, PAD_RADIUS_M, return_length=True))
    return AntipodalInput(
        points=work,
        normals=estimate_normals(work),
        coll_obj=voxelise(obj, COLLISION_VOXEL_M),
        coll_scene=voxelise(near_scene, SCENE_VOXEL_M),
        zbuf=build_zbuffer(obj, scene),
        table=table,
        n_ref=max(float(n_ref), 1.0),
        centroid=centre_of_mass_estimate(work),
    )


def centre_of_mass_estimate(points: np.ndarray) -> np.ndarray:
    """The object's centre from one view: the observed cloud's centroid moved along its viewing
    ray by ``COM_DEPTH_PER_STD`` x the cloud's lateral standard deviation (its half size across
    the ray).  A single view sees only the near side, whose centroid lies in front of the centre
    of mass: by 1.41 cm (sd 0.46) over 240 rendered views of the similar objects, against
    0.19 cm across the ray; the rule leaves 0.49 cm of error instead of 1.43 and scales with the
    object (a sphere's visible side gives 4/3, a face-on cube's 1.7)."""
    p = np.asarray(points, dtype=np.float64)
    m = p.mean(axis=0)
    ray = m / max(float(np.linalg.norm(m)), 1e-9)
    q = p - m
    lateral = q - np.outer(q @ ray, ray)
    var = np.linalg.eigvalsh(lateral.T @ lateral / len(p))[-2:]  # the two across the ray
    return m + COM_DEPTH_PER_STD * float(np.mean(np.sqrt(np.maximum(var, 0.0)))) * ray


def _cone(cfg: ScoringConfig) -> float:
    return float(np.arctan(cfg.friction_mu))


def _angle_quality(cosang: np.ndarray, alpha: float) -> np.ndarray:
    """1 at perfect alignment, 0 at (and beyond) the friction-cone half angle ``alpha``."""
    return np.clip(1.0 - np.arccos(np.clip(cosang, -1.0, 1.0)) / alpha, 0.0, 1.0)


def _revealed(xv: np.ndarray) -> np.ndarray:
    """How much of a closing the silhouette vouches for: 1 - (x . ray)^2, the squared length of
    the closing axis projected into the image plane.  A closing across the image is bounded by
    the two silhouette sides; one along the ray only by surfaces the view cannot see."""
    return np.clip(1.0 - np.square(xv), 0.0, 1.0)


def contact_terms(
    obs: AntipodalInput, idx: np.ndarray, x: np.ndarray, cfg: ScoringConfig
) -> dict[str, np.ndarray]:
    """Approach-independent terms of C contacts (vectorised over contacts and points).

    idx: (C,) contact point indices; x: (C, 3) unit closing axes, camera frame.
    Returns (C,) arrays: ``q_near``, ``support_near``, ``far_face``, ``fits`` (bool),
    ``opening`` (m), ``centre_s`` (grasp origin offset from p1 along x, m), ``first_pass``.
    """
    P, Nn = obs.points, obs.normals
    alpha = _cone(cfg)
    p1 = P[idx]  # (C, 3)
    x = x.astype(np.float32)
    # d = P - p1 per contact, expanded through matmuls instead of a (C, N, 3) array.
    s = x @ P.T - np.sum(x * p1, axis=1, keepdims=True)  # (C, N) along the closing axis
    d2 = np.sum(P * P, axis=1)[None] - 2.0 * (p1 @ P.T) + np.sum(p1 * p1, axis=1, keepdims=True)
    r2 = d2 - s * s  # (C, N) squared distance to the closing line
    cyl = (r2 < PAD_RADIUS_M**2) & (s > -FACE_TOL_M) & (s < gripper.MAX_OPENING_M + 0.02)
    w_vis = np.max(np.where(cyl, s, 0.0), axis=1)  # (C,)
    support_near = np.minimum(
        1.0, np.sum(cyl & (s <= FACE_TOL_M), axis=1) / (SUPPORT_FRACTION * obs.n_ref)
    )
    q_near = _angle_quality(-np.sum(Nn[idx] * x, axis=1), alpha)
    align = x @ Nn.T  # (C, N): far normals should point along +x
    far = cyl & (s >= w_vis[:, None] - FACE_TOL_M) & (s > 2 * FACE_TOL_M)
    good = far & (align >= np.cos(alpha))
    n_good = good.sum(axis=1)
    rows, cols = np.nonzero(good)
    q_far = np.bincount(rows, _angle_quality(align[rows, cols], alpha), minlength=len(idx))
    q_far = q_far / np.maximum(n_good, 1)
    far_obs = q_far * np.minimum(1.0, n_good / (SUPPORT_FRACTION * obs.n_ref))
    fits = w_vis + 2 * CLEARANCE_M <= gripper.MAX_OPENING_M
    # Far finger scan: inner face at w_vis + CLEARANCE + k * step, centre half a finger beyond.
    max_inner = gripper.MAX_OPENING_M - CLEARANCE_M
    k = np.arange(int(np.ceil(gripper.MAX_OPENING_M / SCAN_STEP_M)) + 1)
    inner = w_vis[:, None] + CLEARANCE_M + k[None, :] * SCAN_STEP_M  # (C, K)
    centre = inner + gripper.FINGER_THICKNESS_M / 2
    q = p1[:, None, :] + centre[..., None] * x[:, None, :]  # (C, K, 3)
    free = (obs.zbuf.classify(q) == FREE) & (inner <= max_inner + 1e-9)
    first = np.argmax(free, axis=1)
    bounded = free.any(axis=1)  # the closing ends in seen free space
    s_inner = np.where(bounded, inner[np.arange(len(idx)), first], max_inner)
    opening = s_inner + CLEARANCE_M
    # The far face is unseen (unknown, not bad) when the ideal far face (normal +x) faces away
    # from the camera and the closing leaves the object beside the silhouette rather than
    # through a visible face (whose observed normals then decide).
    p2 = p1 + w_vis[:, None] * x
    xv = np.sum(x * p2, axis=1) / np.linalg.norm(p2, axis=1)  # x . ray at the far end
    q_exit = q[np.arange(len(idx)), first]
    through_face = bounded & obs.zbuf.object_behind(q_exit, EXIT_DEPTH_M)
    unseen = (xv > -UNSEEN_COS) & ~through_face
    far_face = np.where(unseen, np.maximum(far_obs, U_FACE * _revealed(xv)), far_obs)
    return {
        "q_near": q_near,
        "support_near": support_near,
        "far_face": far_face,
        "fits": fits,
        "opening": opening,
        "centre_s": (s_inner - CLEARANCE_M) / 2,
        "bounded": bounded,
        # centring is left to the final score: ranked in here, it filled the kept contacts with
        # central closings the hand cannot reach (a deep box: none survived collision)
        "first_pass": q_near * support_near * fits * np.where(bounded, far_face, U_SPACE),
    }


def centring(
    origins: np.ndarray, axes: np.ndarray, centroid: np.ndarray, sigma: float
) -> np.ndarray:
    """exp(-(d / sigma)^2), d = distance from ``centroid`` to the closing line (origin, axis).

    A parallel-jaw grasp turns about its closing axis under gravity's torque, which grows with
    the centre of mass's distance from that line; the observed cloud's centroid estimates the
    centre of mass.  Measured over 2382 executed top-5 grasps of random views (similar group):
    SR 0.67 / 0.56 / 0.38 / 0.16 at grasp-centre offsets from the true centre of < 1 / 1-2 /
    2-3 / 3-4.5 cm, the extra failures mostly drops during the lift; sigma 3 cm follows that
    fall-off.  ``sigma`` 0 turns the term off.  origins, axes: (G, 3); returns (G,).
    """
    if sigma <= 0:
        return np.ones(len(origins))
    r = np.asarray(centroid, dtype=np.float64) - np.asarray(origins, dtype=np.float64)
    ax = np.asarray(axes, dtype=np.float64)
    along = np.sum(r * ax, axis=-1, keepdims=True)
    d2 = np.sum(np.square(r - along * ax), axis=-1)
    return np.exp(-d2 / (sigma * sigma))


def _approach_basis(p1: np.ndarray, x: np.ndarray, down: np.ndarray) -> np.ndarray:
    """(C, 3) unit b1 ⊥ x: the viewing direction at p1 projected off x (fallbacks: down, cam x)."""
    out = np.zeros_like(x, dtype=np.float64)
    done = np.zeros(len(x), dtype=bool)
    ray = p1 / np.linalg.norm(p1, axis=1, keepdims=True)
    for e in (ray, np.broadcast_to(down, x.shape), np.broadcast_to([1.0, 0, 0], x.shape)):
        b = e - np.sum(e * x, axis=1, keepdims=True) * x
        n = np.linalg.norm(b, axis=1)
        use = ~done & (n > 0.3)
        out[use] = b[use] / n[use, None]
        done |= use
    return out


def _down(obs: AntipodalInput) -> np.ndarray:
    return -obs.table[0] if obs.table is not None else np.array([0.0, 1.0, 0.0])


def grasp_poses(
    p1: np.ndarray, x: np.ndarray, phi: np.ndarray, centre_s: np.ndarray, down: np.ndarray
) -> np.ndarray:
    """(C,3) contacts, (C,3) axes, (C,A) approach angles, (C,) origin offsets -> (C,A,4,4)."""
    x = x.astype(np.float64)
    b1 = _approach_basis(p1.astype(np.float64), x, down)
    b2 = np.cross(x, b1)
    z = np.cos(phi)[..., None] * b1[:, None] + np.sin(phi)[..., None] * b2[:, None]  # (C,A,3)
    xx = np.broadcast_to(x[:, None, :], z.shape)
    y = np.cross(z, xx)
    T = np.zeros((*phi.shape, 4, 4))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2] = xx, y, z
    T[..., :3, 3] = (p1 + centre_s[:, None] * x)[:, None, :]
    T[..., 3, 3] = 1.0
    return T


def lift_off_table(
    poses: np.ndarray, openings: np.ndarray, table: tuple[np.ndarray, float] | None
) -> np.ndarray:
    """Back grasps off along -z so the fingertips clear the table by TABLE_CLEAR_M.

    poses (G, 4, 4), openings (G,) -> shifted copy of poses.  Flat objects are grasped from
    above with the contact high on the pads instead of the tips under the table; the shift
    is capped at MAX_DEPTH_SHIFT_M so the contact stays on the pads.  Approaches that do not
    descend (z . up > -0.1) are not shifted (backing off would not raise them).
    """
    if table is None or len(poses) == 0:
        return poses
    n, d = table
    centres, halves = collision.box_arrays(openings)
    corners = collision.box_corners(poses, centres[:, :2], halves[:, :2])  # fingers only
    h_min = np.min(corners @ n + d, axis=1)  # (G,) lowest fingertip corner above the table
    descend = -(poses[:, :3, 2] @ n)  # height gained per metre backed off
    shift = np.where(
        descend > 0.1,
        np.clip((TABLE_CLEAR_M - h_min) / np.maximum(descend, 0.1), 0.0, MAX_DEPTH_SHIFT_M),
        0.0,
    )
    out = poses.copy()
    out[:, :3, 3] -= shift[:, None] * poses[:, :3, 2]
    return out


def _finger_samples(openings: np.ndarray) -> np.ndarray:
    """(G,) openings -> (G, 12, 3) points across both fingers' mid planes, grasp frame."""
    ys = (-gripper.FINGER_WIDTH_M / 4, gripper.FINGER_WIDTH_M / 4)
    zs = (-gripper.FINGER_DEPTH_M / 3, 0.0, gripper.FINGER_DEPTH_M / 3)
    yz = np.array([(y, z) for y in ys for z in zs])  # (6, 2)
    fx = openings / 2 + gripper.FINGER_THICKNESS_M / 2  # (G,)
    out = np.zeros((len(openings), 12, 3))
    out[:, :6, 0], out[:, 6:, 0] = -fx[:, None], fx[:, None]
    out[:, :, 1:] = np.concatenate([yz, yz])[None]
    return out


def score_grasps(
    obs: AntipodalInput, idx: np.ndarray, x: np.ndarray, phi: np.ndarray, cfg: ScoringConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised scores of C contacts x A approach angles.

    idx: (C,) contact indices; x: (C, 3) unit closing axes; phi: (C, A) approach angles (rad)
    about x, 0 = the viewing direction.  Returns poses (C, A, 4, 4) camera frame, openings
    (C, A) metres, scores (C, A) in [0, 1] (0 = infeasible: too wide, collision, below table).
    """
    C, A = phi.shape
    t = contact_terms(obs, idx, x, cfg)
    poses = grasp_poses(obs.points[idx], x, phi, t["centre_s"], _down(obs))
    openings = np.repeat(t["opening"], A)
    flat = lift_off_table(poses.reshape(-1, 4, 4), openings, obs.table)
    poses = flat.reshape(C, A, 4, 4)
    centres, halves = collision.box_arrays(openings)
    hit = collision.points_in_boxes(obs.coll_obj, flat, centres, halves)
    region_c = np.zeros((len(openings), 1, 3))
    region_h = np.stack(
        [
            openings / 2,
            np.full_like(openings, gripper.FINGER_WIDTH_M / 2),
            np.full_like(openings, gripper.FINGER_DEPTH_M / 2),
        ],
        axis=-1,
    )[:, None, :]
    # the scene (table, walls) must also clear the hand's whole approach from the pre-grasp,
    # or physics fails the grasp before it closes (most failures were pregrasp collisions)
    sw_c, sw_h = collision.sweep(centres, halves)
    scene_c = np.concatenate([sw_c, region_c], axis=1)
    scene_h = np.concatenate([sw_h, region_h], axis=1)
    hit |= collision.points_in_boxes(obs.coll_scene, flat, scene_c, scene_h)
    if obs.table is not None:
        hit |= collision.below_plane(flat, sw_c, sw_h, obs.table, TABLE_TOL_M)
    local = _finger_samples(openings)  # (G, 12, 3)
    world = np.einsum("gij,gsj->gsi", flat[:, :3, :3], local) + flat[:, None, :3, 3]
    occ = np.mean(obs.zbuf.classify(world) == OCCLUDED, axis=1)
    far = np.repeat(np.where(t["bounded"], t["far_face"], U_SPACE), A)
    base = np.repeat(t["q_near"] * t["support_near"] * t["fits"], A)
    scores = base * ((1.0 - occ) * far + occ * U_SPACE) * ~hit
    scores = scores * centring(flat[:, :3, 3], flat[:, :3, 0], obs.centroid, cfg.com_sigma_m)
    return poses, openings.reshape(C, A), scores.reshape(C, A)


def _naive_inside(p_local: np.ndarray, boxes: list[gripper.Box]) -> bool:
    for b in boxes:
        if all(abs(p_local[i] - b.center[i]) <= b.half[i] for i in range(3)):
            return True
    return False


def score_grasps_naive(
    obs: AntipodalInput, idx: np.ndarray, x: np.ndarray, phi: np.ndarray, cfg: ScoringConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Loop reference of :func:`score_grasps` (same inputs and outputs), for tests only."""
    alpha = _cone(cfg)
    C, A = phi.shape
    poses = np.zeros((C, A, 4, 4))
    openings = np.zeros((C, A))
    scores = np.zeros((C, A))
    down = _down(obs)
    for c in range(C):
        p1 = obs.points[idx[c]].astype(np.float64)
        xc = x[c].astype(np.float64)
        n_near = 0
        in_cyl = []
        for j in range(len(obs.points)):
            d = obs.points[j].astype(np.float64) - p1
            s = float(d @ xc)
            r2 = float(d @ d) - s * s
            if r2 < PAD_RADIUS_M**2 and -FACE_TOL_M < s < gripper.MAX_OPENING_M + 0.02:
                in_cyl.append((j, s))
                n_near += s <= FACE_TOL_M
        w_vis = max([0.0] + [s for _, s in in_cyl])
        support_near = min(1.0, n_near / (SUPPORT_FRACTION * obs.n_ref))
        q_near = float(_angle_quality(-float(obs.normals[idx[c]] @ xc), alpha))
        good_q = []
        for j, s in in_cyl:
            a = float(obs.normals[j] @ xc)
            if s >= w_vis - FACE_TOL_M and s > 2 * FACE_TOL_M and a >= np.cos(alpha):
                good_q.append(float(_angle_quality(a, alpha)))
        far_obs = 0.0
        if good_q:
            far_obs = np.mean(good_q) * min(1.0, len(good_q) / (SUPPORT_FRACTION * obs.n_ref))
        fits = w_vis + 2 * CLEARANCE_M <= gripper.MAX_OPENING_M
        max_inner = gripper.MAX_OPENING_M - CLEARANCE_M
        s_inner, bounded = max_inner, False
        inner = w_vis + CLEARANCE_M
        for _ in range(int(np.ceil(gripper.MAX_OPENING_M / SCAN_STEP_M)) + 1):
            q = p1 + (inner + gripper.FINGER_THICKNESS_M / 2) * xc
            if inner <= max_inner + 1e-9 and obs.zbuf.classify(q[None])[0] == FREE:
                s_inner, bounded = inner, True
                break
            inner += SCAN_STEP_M
        opening = s_inner + CLEARANCE_M
        centre_s = (s_inner - CLEARANCE_M) / 2
        p2 = p1 + w_vis * xc
        xv = float(xc @ p2) / np.linalg.norm(p2)
        q_exit = p1 + (s_inner + gripper.FINGER_THICKNESS_M / 2) * xc
        through = bounded and bool(obs.zbuf.object_behind(q_exit[None], EXIT_DEPTH_M)[0])
        unseen = xv > -UNSEEN_COS and not through
        far_face = max(far_obs, U_FACE * max(0.0, 1.0 - xv * xv)) if unseen else far_obs
        for a in range(A):
            T = grasp_poses(
                p1[None], xc[None], phi[c : c + 1, a : a + 1], np.array([centre_s]), down
            )[0, 0]
            T = lift_off_table(T[None], np.array([opening]), obs.table)[0]
            poses[c, a], openings[c, a] = T, opening
            R, o = T[:3, :3], T[:3, 3]
            boxes = gripper.hand_boxes(opening)
            region = gripper.closing_region(opening)
            hit = any(_naive_inside(R.T @ (p - o), boxes) for p in obs.coll_obj)
            sweep = [gripper.swept(b) for b in boxes]
            hit = hit or any(_naive_inside(R.T @ (p - o), [*sweep, region]) for p in obs.coll_scene)
            if obs.table is not None:
                n, dd = obs.table
                for b in sweep:
                    for corner in collision._CORNERS:
                        cw = R @ (np.array(b.center) + corner * np.array(b.half)) + o
                        hit = hit or float(n @ cw + dd) < -TABLE_TOL_M
            samples = _finger_samples(np.array([opening]))[0]
            occ = np.mean([obs.zbuf.classify((R @ sp + o)[None])[0] == OCCLUDED for sp in samples])
            far = (1.0 - occ) * (far_face if bounded else U_SPACE) + occ * U_SPACE
            r = obs.centroid - o
            d = float(np.linalg.norm(r - (r @ R[:, 0]) * R[:, 0]))
            com = np.exp(-((d / cfg.com_sigma_m) ** 2)) if cfg.com_sigma_m > 0 else 1.0
            scores[c, a] = 0.0 if hit else q_near * support_near * fits * far * com
    return poses, openings, scores


def sample_candidates(
    obs: AntipodalInput, rng: np.random.Generator, cfg: ScoringConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw contacts, tilted closing axes and approach angles.

    Returns idx (C,), x (C, 3) unit closing axes, phi (C, A) approach angles (rad), with
    C = min(scoring.n_candidates, N) and A = scoring.approach_angles.
    """
    N = len(obs.points)
    C = min(cfg.n_candidates, N)
    A = cfg.approach_angles
    idx = rng.choice(N, size=C, replace=False)
    n1 = obs.normals[idx].astype(np.float64)
    r = rng.normal(size=(C, 3))
    u = r - np.sum(r * n1, axis=1, keepdims=True) * n1
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    theta = TILT_FRACTION * _cone(cfg) * np.sqrt(rng.random(C))
    x = -n1 * np.cos(theta)[:, None] + u * np.sin(theta)[:, None]
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    base = np.linspace(-APPROACH_SPAN, APPROACH_SPAN, A) if A > 1 else np.zeros(1)
    jitter = APPROACH_SPAN / max(A - 1, 1) / 2
    phi = base[None, :] + rng.uniform(-jitter, jitter, size=(C, A))
    return idx, x, phi


def detect_observation(
    obs: AntipodalInput | None, rng: np.random.Generator, cfg: ScoringConfig
) -> Grasps:
    """One detection on a prepared view: feasible grasps (score > 0), best first."""
    if obs is None:
        return Grasps.empty()
    idx, x, phi = sample_candidates(obs, rng, cfg)
    first = contact_terms(obs, idx, x, cfg)["first_pass"]
    order = np.argsort(-first, kind="stable")[:KEEP_CONTACTS]
    order = order[first[order] > 0]
    if len(order) == 0:
        return Grasps.empty()
    poses, openings, scores = score_grasps(obs, idx[order], x[order], phi[order], cfg)
    poses, openings, scores = poses.reshape(-1, 4, 4), openings.ravel(), scores.ravel()
    keep = scores > 0
    return Grasps(poses[keep], openings[keep].astype(np.float64), scores[keep]).sorted()


def detect(
    obj_points: np.ndarray,
    scene_points: np.ndarray,
    rng: np.random.Generator,
    cfg: ScoringConfig,
    table: tuple[np.ndarray, float] | None = None,
) -> Grasps:
    """Antipodal grasps on one view.

    obj_points: (N, 3) float32 object cloud, camera frame, metres, padding removed;
    scene_points: (M, 3) table/wall points, camera frame; table: plane n.p + d = 0 in the
    camera frame with n (3,) pointing up, or None.  Returns :class:`Grasps` (poses (G, 4, 4)
    camera frame, widths = hand opening (G,) m, scores (G,) in (0, 1]) sorted best first;
    empty when fewer than MIN_POINTS object points are seen.  Deterministic given ``rng``.
    """
    return detect_observation(prepare(obj_points, scene_points, table), rng, cfg)
