"""A second weight-free grasp detector that reads a TSDF volume (GIGA / TRG style input).

It shares nothing with the antipodal detector: no surface sampling, no friction cones.  The
masked depth of one view is fused into an Open3D ``UniformTSDFVolume`` (camera frame = volume
frame).  The truncation distance doubles as a *thickness prior*: Open3D writes negative TSDF
values up to ``sdf_trunc`` behind each observed surface, so setting it to the object's smaller
visible extent turns the single-view band into a solid guess of the object's hidden depth.
Voxels at or behind the zero crossing (observed) form the occupancy.

Candidates come from the occupancy's principal axes: closing axes along and between the two minor
axes (and the major one), approach directions on a circle around each closing axis, centres along
the major axis.  Each candidate is then fitted and checked against the voxels, vectorised over
all candidates at once:

* recentred on the occupied span between the pads; width = span + 2 x ``CLEARANCE_M``, rejected
  when it exceeds ``gripper.MAX_OPENING_M``;
* pushed along the approach until the object's front meets the palm (full pad engagement), or
  half that depth;
* rejected when occupied voxels or scene points fall inside the hand boxes swept over the
  approach (pre-grasp to grasp), or any hand-box corner lies below the table plane.

Score in [0, 1]: pad coverage (fraction of the pad area with occupied voxels at both contact
faces) x approach from the camera's side x centring on the object x a small preference for
narrower openings.  Open3D's voxel index order is x-major: ``i = ix * R^2 + iy * R + iz``.
"""

from __future__ import annotations

import numba
import numpy as np
import open3d as o3d

from pipeline.errors import MvpError
from pipeline.grasps import collision, gripper
from pipeline.grasps.types import Grasps
from pipeline.sim.camera import backproject

CLEARANCE_M = 0.005  # free gap between each pad and the occupied span, per side
TABLE_CLEARANCE_M = 0.002  # hand boxes must stay this far above the table plane
PALM_CLEARANCE_M = 0.004  # gap between the object's front and the palm at full depth
THICKNESS_FACTOR = 0.25  # hidden depth assumed behind the surface / smaller visible extent
MIN_POINTS = 20  # fewer masked pixels than this = nothing to grasp
MIN_PAD_VOXELS = 3
MAX_RESOLUTION = 96  # voxels per side of the (cubic) volume; coarser voxels beyond
MAX_OCCUPIED = 1500  # voxels kept (random subset) for the candidate checks
MAX_SCENE = 1500
N_APPROACH = 12  # approach directions per closing axis
LATERAL_OFFSETS_M = (0.0, 0.012, -0.012)
N_THETA = 6  # closing axes in the plane of the two minor axes
DEPTH_FRACTIONS = (1.0, 0.5)


def _check_inputs(depth, mask, intrinsics, scene_points, table, voxel_m) -> None:
    if depth.ndim != 2 or mask.shape != depth.shape:
        raise MvpError(
            f"depth {depth.shape} and mask {mask.shape} must be (H, W) images of the same size"
        )
    if mask.dtype != bool:
        raise MvpError(f"mask must be a bool (H, W) array, got {mask.dtype}; pass mask > 0")
    if len(intrinsics) != 4 or not all(np.isfinite(intrinsics)) or min(intrinsics[:2]) <= 0:
        raise MvpError(f"intrinsics={intrinsics}: expected (fx, fy, cx, cy) in pixels, fx, fy > 0")
    if scene_points.ndim != 2 or scene_points.shape[1] != 3:
        raise MvpError(f"scene_points must be (M, 3) camera-frame metres, got {scene_points.shape}")
    if not 0.0005 <= voxel_m <= 0.05:
        raise MvpError(f"voxel_m={voxel_m}: use a voxel size between 0.0005 and 0.05 m")
    if table is not None:
        n = np.asarray(table[0], dtype=np.float64)
        if n.shape != (3,) or not np.isclose(np.linalg.norm(n), 1.0, atol=1e-3):
            raise MvpError(
                "table=(normal, offset): normal must be a unit (3,) vector in the camera frame "
                "pointing up (away from the table), plane {p: normal . p + offset = 0}"
            )


def fuse_tsdf(
    depth: np.ndarray,
    mask: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    points: np.ndarray,
    voxel_m: float,
    sdf_trunc: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Integrate the masked depth into a cubic UniformTSDFVolume around ``points``.

    Returns (tsdf (R, R, R) in [-1, 1], weight (R, R, R), origin (3,) camera frame, voxel metres).
    Pixels outside ``mask`` are zeroed, which Open3D skips (unobserved, weight 0).
    """
    h, w = depth.shape
    lo = points.min(axis=0) - sdf_trunc - 2 * voxel_m
    hi = points.max(axis=0) + sdf_trunc + 2 * voxel_m
    length = float((hi - lo).max())
    res = int(np.ceil(length / voxel_m))
    if res > MAX_RESOLUTION:
        res = MAX_RESOLUTION
        voxel_m = length / res
    length = res * voxel_m
    centre = (lo + hi) / 2
    origin = centre - length / 2
    vol = o3d.pipelines.integration.UniformTSDFVolume(
        length=length,
        resolution=res,
        sdf_trunc=float(sdf_trunc),
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
        origin=origin.reshape(3, 1),
    )
    d = np.where(mask, depth, 0.0).astype(np.float32)
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.zeros((h, w, 3), dtype=np.uint8)),
        o3d.geometry.Image(np.ascontiguousarray(d)),
        depth_scale=1.0,
        depth_trunc=float(d.max()) + 1.0,
        convert_rgb_to_intensity=False,
    )
    fx, fy, cx, cy = (float(x) for x in intrinsics)
    intr = o3d.camera.PinholeCameraIntrinsic(w, h, fx, fy, cx, cy)
    vol.integrate(rgbd, intr, np.eye(4))
    tw = np.asarray(vol.extract_volume_tsdf()).reshape(res, res, res, 2)
    return tw[..., 0], tw[..., 1], origin, voxel_m


def occupied_voxels(
    tsdf: np.ndarray, weight: np.ndarray, origin: np.ndarray, voxel_m: float, sdf_trunc: float
) -> np.ndarray:
    """(K, 3) centres (camera frame) of observed voxels at or behind the surface."""
    occ = (weight > 0) & (tsdf * sdf_trunc <= voxel_m / 2)
    idx = np.argwhere(occ)  # (K, 3) ix, iy, iz (x-major order, see module doc)
    return origin + (idx + 0.5) * voxel_m


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _candidate_frames(
    centroid: np.ndarray, axes: np.ndarray, extent: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(G, 3) centres and (G, 3, 3) rotations (columns x closing, y, z approach), camera frame.

    Lateral offsets along the pads' y axis let a grasp ride up the object, away from the table,
    when the 6 cm tall palm would otherwise touch it.
    """
    e1, e2, e3 = axes.T
    thetas = np.arange(N_THETA) * (np.pi / N_THETA) + rng.uniform(-0.05, 0.05, N_THETA)
    closings = [np.cos(t) * e2 + np.sin(t) * e3 for t in thetas] + [e1]
    phis = (np.arange(N_APPROACH) + rng.uniform(0, 1)) * (2 * np.pi / N_APPROACH)
    offsets = np.array([-0.25, 0.0, 0.25]) * extent[0]
    # the loops' arithmetic, vectorised over approach x offset x lateral offset (so the same
    # values, bit for bit: test_candidate_frames_match_loop); cos / sin stay scalar calls
    cos_p = np.array([np.cos(phi) for phi in phis])[:, None]
    sin_p = np.array([np.sin(phi) for phi in phis])[:, None]
    base = centroid + offsets[:, None] * e1  # (S, 3)
    lateral = np.array(LATERAL_OFFSETS_M)[:, None]  # (L, 1)
    n_rep = len(offsets) * len(LATERAL_OFFSETS_M)
    centres, rots = [], []
    for x in closings:
        x = _unit(x)
        a = _unit(np.cross(x, e1 if abs(x @ e1) < 0.9 else e2))
        b = np.cross(x, a)
        z = cos_p * a + sin_p * b  # (N_APPROACH, 3)
        y = np.cross(z, x)
        R = np.stack([np.broadcast_to(x, z.shape), y, z], axis=-1)  # (N_APPROACH, 3, 3)
        centres.append(
            (base[None, :, None] + lateral[None, None] * y[:, None, None]).reshape(-1, 3)
        )
        rots.append(np.repeat(R, n_rep, axis=0))
    return np.concatenate(centres), np.concatenate(rots)


def _candidate_frames_reference(
    centroid: np.ndarray, axes: np.ndarray, extent: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_candidate_frames` one candidate at a time, as first written (the specification:
    ``test_candidate_frames_match_loop``; ``benchmarks/detectors.py``'s baseline)."""
    e1, e2, e3 = axes.T
    thetas = np.arange(N_THETA) * (np.pi / N_THETA) + rng.uniform(-0.05, 0.05, N_THETA)
    closings = [np.cos(t) * e2 + np.sin(t) * e3 for t in thetas] + [e1]
    phis = (np.arange(N_APPROACH) + rng.uniform(0, 1)) * (2 * np.pi / N_APPROACH)
    offsets = np.array([-0.25, 0.0, 0.25]) * extent[0]
    centres, rots = [], []
    for x in closings:
        x = _unit(x)
        a = _unit(np.cross(x, e1 if abs(x @ e1) < 0.9 else e2))
        b = np.cross(x, a)
        for phi in phis:
            z = np.cos(phi) * a + np.sin(phi) * b
            y = np.cross(z, x)
            R = np.column_stack([x, y, z])
            for s in offsets:
                for dy in LATERAL_OFFSETS_M:
                    centres.append(centroid + s * e1 + dy * y)
                    rots.append(R)
    return np.array(centres), np.array(rots)


def _swept_boxes(widths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hand boxes swept from pre-grasp to grasp: centres (G, 3, 3) and halves (G, 3, 3)."""
    off = gripper.PREGRASP_OFFSET_M
    c, hlf = gripper.hand_box_arrays(widths)
    c[..., 2] -= off / 2
    hlf[..., 2] += off / 2
    return c, hlf


def _swept_boxes_reference(widths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_swept_boxes` from ``gripper.hand_boxes`` one grasp at a time (the baseline)."""
    off = gripper.PREGRASP_OFFSET_M
    c = np.zeros((len(widths), 3, 3))
    hlf = np.zeros((len(widths), 3, 3))
    for g, w in enumerate(widths):
        for k, box in enumerate(gripper.hand_boxes(float(w))):
            c[g, k] = box.center
            hlf[g, k] = box.half
    c[..., 2] -= off / 2
    hlf[..., 2] += off / 2
    return c, hlf


def _inside_any(local: np.ndarray, c: np.ndarray, hlf: np.ndarray) -> np.ndarray:
    """local (G, K, 3) points in grasp frames; boxes (G, B, 3) -> (G,) any point inside any box.

    A compiled loop that stops at a grasp's first chunk of points with one inside a box.  It
    compares as :func:`_inside_any_numpy` does (float32 points promoted to float64 against
    float64 boxes, strict ``<``), so the result is the same
    (``test_box_test_matches_naive_reference``).
    """
    out = np.empty(local.shape[0], dtype=bool)
    _inside_any_kernel(
        np.ascontiguousarray(local, dtype=np.float32),
        np.ascontiguousarray(c, dtype=np.float64),
        np.ascontiguousarray(hlf, dtype=np.float64),
        out,
    )
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _inside_any_kernel(local, c, hlf, out):  # pragma: no cover (compiled)
    K = local.shape[1]
    for g in range(local.shape[0]):
        hit = False
        for b in range(c.shape[1]):
            c0, c1, c2 = c[g, b, 0], c[g, b, 1], c[g, b, 2]
            h0, h1, h2 = hlf[g, b, 0], hlf[g, b, 1], hlf[g, b, 2]
            k0 = 0
            while k0 < K and not hit:  # branch-free chunks of points, then the early exit
                k1 = min(K, k0 + collision.CHUNK)
                for k in range(k0, k1):
                    hit |= (
                        (abs(np.float64(local[g, k, 0]) - c0) < h0)
                        & (abs(np.float64(local[g, k, 1]) - c1) < h1)
                        & (abs(np.float64(local[g, k, 2]) - c2) < h2)
                    )
                k0 = k1
            if hit:
                break
        out[g] = hit


def _inside_any_numpy(local: np.ndarray, c: np.ndarray, hlf: np.ndarray) -> np.ndarray:
    """:func:`_inside_any` as numpy broadcasts, one box at a time on (G, K) slices (the
    baseline of ``benchmarks/detectors.py``)."""
    hit = np.zeros(local.shape[:2], dtype=bool)
    for b in range(c.shape[1]):
        inside = np.abs(local[..., 0] - c[:, b, None, 0]) < hlf[:, b, None, 0]
        for ax in (1, 2):
            inside &= np.abs(local[..., ax] - c[:, b, None, ax]) < hlf[:, b, None, ax]
        hit |= inside
    return hit.any(axis=1)


def _inside_any_naive(local: np.ndarray, c: np.ndarray, hlf: np.ndarray) -> np.ndarray:
    """Reference for :func:`_inside_any` (loops; tests only)."""
    out = np.zeros(local.shape[0], dtype=bool)
    for g in range(local.shape[0]):
        for b in range(c.shape[1]):
            for p in local[g]:
                if all(abs(p[a] - c[g, b, a]) < hlf[g, b, a] for a in range(3)):
                    out[g] = True
    return out


def _to_local(points: np.ndarray, centres: np.ndarray, rots: np.ndarray) -> np.ndarray:
    """points (K, 3), frames (G, 3), (G, 3, 3) -> (G, K, 3) float32 coordinates in each frame."""
    rel = points[None].astype(np.float32) - centres[:, None].astype(np.float32)  # (G, K, 3)
    return np.matmul(rel, rots.astype(np.float32))


def _box_corners(c: np.ndarray, hlf: np.ndarray) -> np.ndarray:
    """(G, B, 3) boxes -> (G, B*8, 3) corners in the grasp frame."""
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
    corners = c[:, :, None, :] + hlf[:, :, None, :] * signs[None, None]
    return corners.reshape(c.shape[0], -1, 3)


def detect_tsdf(
    depth: np.ndarray,
    mask: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    scene_points: np.ndarray,
    rng: np.random.Generator,
    table: tuple[np.ndarray, float] | None = None,
    voxel_m: float = 0.004,
    max_grasps: int = 64,
) -> Grasps:
    """Parallel-jaw grasps from the TSDF of one masked view.

    depth:        (H, W) float32 metric z-depth, metres (background arbitrary; masked out)
    mask:         (H, W) bool, the target object's pixels
    intrinsics:   (fx, fy, cx, cy) pixels, OpenCV pinhole
    scene_points: (M, 3) camera frame, metres: obstacles the hand must not sweep through
    rng:          draws the sampling jitter and the voxel / scene subsets
    table:        (normal (3,), offset) with the plane {p: normal . p + offset = 0} in the camera
                  frame, normal pointing up; hands reaching below it are rejected.  None = no table.
    voxel_m:      TSDF voxel edge, metres
    Returns :class:`Grasps` (camera frame), best first, at most ``max_grasps``; empty when the
    mask holds fewer than MIN_POINTS valid pixels.
    """
    depth = np.asarray(depth)
    mask = np.asarray(mask)
    scene_points = np.asarray(scene_points, dtype=np.float64)
    if scene_points.size == 0:
        scene_points = scene_points.reshape(0, 3)
    _check_inputs(depth, mask, intrinsics, scene_points, table, voxel_m)
    pts = backproject(depth, intrinsics, mask, dtype=np.float64)
    if len(pts) < MIN_POINTS:
        return Grasps.empty()

    # Thickness prior (Open3D's sdf_trunc, see module doc): half the smaller visible extent
    # across the viewing ray, exact for a cylinder seen from its side.  sqrt(12) sigma = the
    # full extent of a uniform spread.
    ray = _unit(pts.mean(axis=0))
    flat = pts - np.outer(pts @ ray, ray)
    flat -= flat.mean(axis=0)
    sv = np.linalg.svd(flat, full_matrices=False, compute_uv=False)
    visible_minor = np.sqrt(12.0) * sv[1] / np.sqrt(len(pts))
    trunc = float(np.clip(THICKNESS_FACTOR * visible_minor, 3 * voxel_m, gripper.MAX_OPENING_M / 2))
    tsdf, weight, origin, vox = fuse_tsdf(depth, mask, intrinsics, pts, voxel_m, trunc)
    occ = occupied_voxels(tsdf, weight, origin, vox, trunc)
    if len(occ) < MIN_POINTS:
        return Grasps.empty()
    if len(occ) > MAX_OCCUPIED:
        occ = occ[rng.choice(len(occ), MAX_OCCUPIED, replace=False)]
    # only scene points the swept hand can reach (palm corner ~0.2 m from the grasp centre)
    reach = 0.25 + float(np.ptp(pts, axis=0).max())
    scene = scene_points[np.linalg.norm(scene_points - pts.mean(axis=0), axis=1) < reach]
    if len(scene) > MAX_SCENE:
        scene = scene[rng.choice(len(scene), MAX_SCENE, replace=False)]

    centroid = occ.mean(axis=0)
    _, _, vt = np.linalg.svd(occ - centroid, full_matrices=False)
    axes = vt.T  # (3, 3) columns e1 (major) .. e3 (minor)
    proj = (occ - centroid) @ axes
    extent = proj.max(axis=0) - proj.min(axis=0)
    centres, rots = _candidate_frames(centroid, axes, extent, rng)

    # -- fit: recentre across the closing axis and measure the span (all candidates at once)
    half_fw, half_fd = gripper.FINGER_WIDTH_M / 2, gripper.FINGER_DEPTH_M / 2
    local = _to_local(occ, centres, rots)  # (G, K, 3)
    col = (np.abs(local[..., 1]) < half_fw) & (np.abs(local[..., 2]) < half_fd)
    xmin = np.where(col, local[..., 0], np.inf).min(axis=1)
    xmax = np.where(col, local[..., 0], -np.inf).max(axis=1)
    widths = np.where(col.sum(axis=1) >= MIN_PAD_VOXELS, xmax - xmin + vox + 2 * CLEARANCE_M, 1.0)
    keep = np.flatnonzero(widths <= gripper.MAX_OPENING_M)
    if not len(keep):
        return Grasps.empty()
    centres, rots, widths, local = centres[keep], rots[keep], widths[keep], local[keep]
    shift_x = (xmin[keep] + xmax[keep]) / 2
    local[..., 0] -= shift_x[:, None]
    centres = centres + rots[:, :, 0] * shift_x[:, None]

    # -- depth: bring the object's front (within the closing region) to the palm, or part way
    between = (np.abs(local[..., 0]) < widths[:, None] / 2) & (np.abs(local[..., 1]) < half_fw)
    zfront = np.where(between, local[..., 2], np.inf).min(axis=1) - vox / 2
    zfront = np.where(np.isfinite(zfront), zfront, 0.0)
    full = zfront + half_fd - PALM_CLEARANCE_M  # > 0: move forward by this much
    nd = len(DEPTH_FRACTIONS)
    shifts = np.stack([np.where(full > 0, f * full, full) for f in DEPTH_FRACTIONS], 1).ravel()
    rep = np.repeat(np.arange(len(centres)), nd)
    centres = centres[rep] + rots[rep, :, 2] * shifts[:, None]
    rots, widths = rots[rep], widths[rep]
    bc, bh = _swept_boxes(widths)

    # -- checks, cheapest first, compressing the candidate set after each
    keep = np.arange(len(centres))
    if table is not None:
        n, off = np.asarray(table[0], dtype=np.float64), float(table[1])
        corners = np.einsum("gij,gkj->gki", rots, _box_corners(bc, bh)) + centres[:, None]
        above = (corners @ n + off).min(axis=1) >= TABLE_CLEARANCE_M
        keep = keep[above & (centres @ n + off > 0)]
    local = local[rep[keep]]
    local[..., 2] -= shifts[keep, None].astype(np.float32)
    free = ~_inside_any(local, bc[keep], bh[keep])
    keep, local = keep[free], local[free]
    if len(scene) and len(keep):
        free = ~_inside_any(_to_local(scene, centres[keep], rots[keep]), bc[keep], bh[keep])
        keep, local = keep[free], local[free]
    if not len(keep):
        return Grasps.empty()
    centres, rots, widths = centres[keep], rots[keep], widths[keep]

    # -- score: pad coverage x approach from the camera side x centring x narrowness
    cell = vox
    ny, nz = int(np.ceil(2 * half_fw / cell)), int(np.ceil(2 * half_fd / cell))
    in_pad = (np.abs(local[..., 1]) < half_fw) & (np.abs(local[..., 2]) < half_fd)
    iy = np.clip(((local[..., 1] + half_fw) / cell).astype(int), 0, ny - 1)
    iz = np.clip(((local[..., 2] + half_fd) / cell).astype(int), 0, nz - 1)
    g_idx = np.broadcast_to(np.arange(len(centres))[:, None], iy.shape)
    face = widths[:, None] / 2 - CLEARANCE_M - 1.5 * vox
    coverage = np.ones(len(centres))
    for side in (-1.0, 1.0):
        near = in_pad & (side * local[..., 0] >= face)
        flat_idx = (g_idx * ny * nz + iy * nz + iz)[near]
        hit = np.bincount(flat_idx, minlength=len(centres) * ny * nz) > 0
        coverage = np.minimum(coverage, hit.reshape(len(centres), -1).mean(axis=1))
    from_camera = (1.0 + rots[:, :, 2] @ ray) / 2  # approach along the line of sight = 1
    off_centre = np.linalg.norm(centres - centroid, axis=1) / max(float(extent[0]), vox)
    centring = np.exp(-((2 * off_centre) ** 2))
    narrow = 1.0 - widths / gripper.MAX_OPENING_M
    scores = (
        np.sqrt(coverage)
        * (0.3 + 0.7 * from_camera)
        * (0.5 + 0.5 * centring)
        * (0.8 + 0.2 * narrow)
    )
    scores = np.clip(scores, 0.0, 1.0)

    poses = np.zeros((len(centres), 4, 4))
    poses[:, :3, :3] = rots
    poses[:, :3, 3] = centres
    poses[:, 3, 3] = 1.0
    out = Grasps(poses, widths.astype(np.float64), scores.astype(np.float64)).sorted()
    return _dedupe(out, vox, max_grasps)


def _dedupe(g: Grasps, vox: float, max_grasps: int) -> Grasps:
    """Keep the best of candidates that collapsed onto the same pose (within a voxel, ~0.1 rad)."""
    key = np.concatenate(
        [np.round(g.poses[:, :3, 3] / vox), np.round(g.poses[:, :3, :3].reshape(-1, 9) * 10)],
        axis=1,
    )
    _, first = np.unique(key, axis=0, return_index=True)
    keep = np.sort(first)[:max_grasps]  # g is sorted: the first occurrence is the best
    return Grasps(g.poses[keep], g.widths[keep], g.scores[keep])
