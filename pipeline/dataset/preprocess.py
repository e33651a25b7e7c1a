"""Observation preprocessing shared by the samples stage and inference (paper §III-B).

The target's binary mask is letterboxed to a square and area-resized to ``mask_size``; the
masked cloud gets random point dropout (training data only) and is farthest-point-sampled to
``n_points`` (fpsample's bucket FPS; padded by repetition when smaller).  No torch here, so the
samples stage does not depend on the model code.
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from pipeline.errors import MvpError

#: fewer target pixels (or back-projected points) than this and a view shows nothing to learn
#: from or act on: the samples stage rejects the draw, the evaluation gives up on the view
MIN_MASK_PIXELS = 10


def resize_mask(mask: np.ndarray, size: int) -> np.ndarray:
    """(H, W) bool -> (size, size) uint8 in {0, 1}.

    Letterboxed (zero-padded symmetrically to a square, so the aspect ratio and the object's
    place in the image survive), then area-averaged and thresholded at 1/2.  A small object that
    no output cell covers by half is kept by any-overlap instead, so a non-empty mask stays so.
    """
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise MvpError(f"mask: expected a 2-D (H, W) array, got shape {m.shape}")
    H, W = m.shape
    S = max(H, W)
    sq = np.zeros((S, S), dtype=np.float32)
    y0, x0 = (S - H) // 2, (S - W) // 2
    sq[y0 : y0 + H, x0 : x0 + W] = m
    # PIL's BOX filter is the exact area average over each output cell
    area = np.asarray(Image.fromarray(sq, mode="F").resize((size, size), Image.Resampling.BOX))
    out = area >= 0.5 - 1e-9
    if not out.any() and m.any():
        out = area > 1e-9
    return out.astype(np.uint8)


def resize_rgb(rgb: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) u1 -> (size, size, 3) u1, letterboxed and area-averaged like :func:`resize_mask`."""
    im = np.asarray(rgb, dtype=np.uint8)
    if im.ndim != 3 or im.shape[2] != 3:
        raise MvpError(f"rgb: expected an (H, W, 3) array, got shape {im.shape}")
    H, W = im.shape[:2]
    S = max(H, W)
    sq = np.zeros((S, S, 3), dtype=np.uint8)
    y0, x0 = (S - H) // 2, (S - W) // 2
    sq[y0 : y0 + H, x0 : x0 + W] = im
    return np.asarray(Image.fromarray(sq, mode="RGB").resize((size, size), Image.Resampling.BOX))


def kdline_height(n: int) -> int:
    """KD-tree height for fpsample's bucket FPS: measured fastest for 1024 samples at
    ~2k (3), ~8k (5) and ~35k (7) points (2 ms, 3.4 ms, 10 ms)."""
    return 3 if n < 5000 else 5 if n < 20000 else 7


def sample_points(points: np.ndarray, n_points: int, start: int = 0) -> np.ndarray:
    """(N, 3) -> (n_points, 3) float32: farthest-point sampling from row ``start`` if
    N > n_points, else the rows tiled in order.

    fpsample's bucket FPS (QuickFPS's KD-tree buckets, ``bucket_fps_kdline_sampling``): the same
    coverage as exhaustive FPS (largest point-to-sample distance 1.62 mm for both on a rendered
    2182-point object) at a third of Open3D's time (1.0 vs 3.4 ms); the decision path pays it on
    every relook.  Rows come back in index order.
    """
    import fpsample

    pts = np.ascontiguousarray(points, dtype=np.float32)
    if len(pts) <= n_points:
        return np.resize(pts, (n_points, 3)).astype(np.float32)  # repeats rows in order
    idx = fpsample.bucket_fps_kdline_sampling(
        pts, n_points, h=kdline_height(len(pts)), start_idx=int(start)
    )
    return pts[np.sort(idx.astype(np.int64))]


def check_observation(mask: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate a (mask, masked cloud) pair; drop non-finite rows and rows behind the camera."""
    m = np.asarray(mask)
    if m.ndim != 2:
        raise MvpError(f"mask: expected a 2-D (H, W) array, got shape {m.shape}")
    if not m.astype(bool).any():
        raise MvpError("mask: empty (no target pixel); check the segmentation of the target object")
    p = np.asarray(points, dtype=np.float32)
    if p.ndim != 2 or p.shape[-1] != 3:
        raise MvpError(f"points: expected an (N, 3) camera-frame cloud, got shape {p.shape}")
    p = p[np.isfinite(p).all(axis=1) & (p[:, 2] > 0)]
    if len(p) == 0:
        raise MvpError(
            "points: no valid point (finite, in front of the camera) under the mask; "
            "check the depth image and that the mask covers the object"
        )
    return m.astype(bool), p


def preprocess_observation(
    mask: np.ndarray,
    points_cam: np.ndarray,
    n_points: int,
    mask_size: int,
    rng: np.random.Generator,
    dropout_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One observation -> the model's inputs (what ``samples.zarr`` stores).

    mask: (H, W) bool, the target's mask; points_cam: (N, 3) the masked cloud, camera frame,
    metres.  A dropout fraction ~ U(0, dropout_max) of the points is removed (paper §III-B
    augmentation) and FPS starts at a random row, both from ``rng``.  Returns mask
    (mask_size, mask_size) uint8 and points (n_points, 3) float32.
    """
    if not 0 <= dropout_max < 1:
        raise MvpError(f"samples.dropout_max={dropout_max}: use a fraction in [0, 1)")
    m, p = check_observation(mask, points_cam)
    if dropout_max > 0:
        keep = rng.random(len(p)) >= rng.uniform(0.0, dropout_max)
        if keep.any():
            p = p[keep]
    start = int(rng.integers(len(p)))
    return resize_mask(m, mask_size), sample_points(p, n_points, start)
