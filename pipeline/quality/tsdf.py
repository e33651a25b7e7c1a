"""View quality ``tsdf``: the paper's recipe with the TSDF grasp detector.

The default quality (``grasp``) scores a view with the antipodal detector, the detector the
evaluation then grasps with.  With ``evaluate.detectors: [tsdf]`` the robot grasps with
:mod:`pipeline.grasps.tsdf_detector` instead, whose best views differ (docs/tsdf_labels.md): this
quality scores each view with that detector, so the labels are the optima of the detector that
will use them.  ``scoring.repeats`` detections per view, each scoring the mean of its
``scoring.top_k`` best grasp scores (missing grasps count 0), as ``grasp`` does.

The detector reads a masked depth image; a stored view keeps its object cloud, in which each
point is one object pixel lifted with the intrinsics (``pipeline.render.split_observation``).
:func:`view_image` projects the points back to their pixels, which gives the masked depth image
exactly, every pixel and its float32 depth.  That holds while the view has at most
``render.n_points`` object pixels (99.8 % of the default's views).  A view with more keeps a
random subset of them, and the image then has the missing pixels as holes.  In the evaluation a
view's cloud holds every pixel, so the oracle scores the image the detector grasps from.
"""

from __future__ import annotations

import numpy as np

from pipeline.config import ScoringConfig
from pipeline.errors import MvpError
from pipeline.grasps.tsdf_detector import detect_tsdf
from pipeline.quality import StoredView
from pipeline.quality.grasp import top_k_mean


def view_image(view: StoredView) -> tuple[np.ndarray, np.ndarray]:
    """(depth (H, W) float32, mask (H, W) bool) of the view's object pixels, from its cloud.

    Each point (x, y, z) is the pixel ((x fx / z + cx), (y fy / z + cy)) rounded, at depth z:
    the inverse of :func:`pipeline.sim.camera.backproject`.  Other pixels have depth 0."""
    fx, fy, cx, cy, width, height = view.intrinsics()
    pts = np.asarray(view.obj_points, dtype=np.float64).reshape(-1, 3)
    depth = np.zeros((height, width), dtype=np.float32)
    mask = np.zeros((height, width), dtype=bool)
    if len(pts) == 0:
        return depth, mask
    z = pts[:, 2]
    if not np.all(z > 0):
        raise MvpError(
            f"data/views/{view.object_id} view {view.view}: object points with z <= 0 cannot "
            "come from this camera; re-run `mvp render`"
        )
    u = np.rint(pts[:, 0] * fx / z + cx).astype(np.int64)
    v = np.rint(pts[:, 1] * fy / z + cy).astype(np.int64)
    if u.min() < 0 or v.min() < 0 or u.max() >= width or v.max() >= height:
        raise MvpError(
            f"data/views/{view.object_id} view {view.view}: object points project outside the "
            f"{width}x{height} image of its 'intrinsics'; re-run `mvp render`"
        )
    depth[v, u] = pts[:, 2].astype(np.float32)
    mask[v, u] = True
    return depth, mask


def detect_view(
    view: StoredView,
    rng: np.random.Generator,
    image: tuple[np.ndarray, np.ndarray] | None = None,
):
    """One TSDF-detector pass over the stored view: its :class:`pipeline.grasps.types.Grasps`.

    ``image`` is :func:`view_image`'s (depth, mask) of the view, computed once by a caller that
    detects several times; None computes it here."""
    depth, mask = view_image(view) if image is None else image
    fx, fy, cx, cy, _, _ = view.intrinsics()
    scene = np.asarray(view.scene_points, dtype=np.float64).reshape(-1, 3)
    return detect_tsdf(depth, mask, (fx, fy, cx, cy), scene, rng, view.table_plane())


def tsdf_quality(view: StoredView, rng: np.random.Generator, cfg: ScoringConfig) -> np.ndarray:
    """(cfg.repeats,) top-k mean TSDF-detector grasp scores of one view, in [0, 1]."""
    image = view_image(view)
    out = np.zeros(cfg.repeats)
    for r in range(cfg.repeats):
        out[r] = top_k_mean(detect_view(view, rng, image).scores, cfg.top_k)
    return out
