"""The pinhole camera: intrinsics from MuJoCo's vertical FOV, back-projection, projection.

MuJoCo renders with square pixels and the principal point at the image centre; pixel (u, v)
covers [u, u+1) x [v, v+1), so its centre sits at u + 0.5: with ``cx = W/2 - 0.5`` integer pixel
indices back-project exactly.  Points are in the OpenCV camera frame (x right, y down, z fwd).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from pipeline.config import CameraConfig
from pipeline.errors import MvpError


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @staticmethod
    def from_config(cfg: CameraConfig) -> Intrinsics:
        fy = 0.5 * cfg.height / np.tan(np.radians(cfg.fovy_deg) / 2)
        return Intrinsics(
            fx=float(fy),
            fy=float(fy),
            cx=cfg.width / 2 - 0.5,
            cy=cfg.height / 2 - 0.5,
            width=cfg.width,
            height=cfg.height,
        )

    def as_dict(self) -> dict:
        return asdict(self)

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])


def backproject(
    depth: np.ndarray,
    K: Intrinsics | Sequence[float],
    mask: np.ndarray | None = None,
    *,
    dtype: npt.DTypeLike = np.float32,
) -> np.ndarray:
    """Depth pixels -> camera-frame points: the one back-projection of the pipeline.

    depth: (H, W) metric z-depth, metres (any float dtype; computed in float64)
    K:     :class:`Intrinsics`, or (fx, fy, cx, cy) in pixels (a real camera's calibration)
    mask:  (H, W) bool, the pixels to lift; None = every pixel
    dtype: of the result: float32 for stored clouds and the model, float64 for the TSDF
    Returns (N, 3) points, OpenCV camera frame (x right, y down, z forward), metres:
    ``((u - cx) z / fx, (v - cy) z / fy, z)`` for each kept pixel in row-major order
    (deterministic).  Pixels with non-finite or non-positive depth (no reading) are skipped.
    """
    fx, fy, cx, cy = (
        (K.fx, K.fy, K.cx, K.cy) if isinstance(K, Intrinsics) else (float(v) for v in K[:4])
    )
    depth = np.asarray(depth)
    valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != depth.shape:
            raise MvpError(
                f"depth {depth.shape} and mask {mask.shape} differ in size; give both at the "
                "camera's resolution"
            )
        valid &= mask
    if fx <= 0 or fy <= 0:
        raise MvpError(f"intrinsics: fx={fx}, fy={fy} must be positive focal lengths in pixels")
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(np.float64)
    # this operation order is the one every stored cloud was computed with: keep it
    pts = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=-1)
    return pts.astype(dtype, copy=False)


def project(points: np.ndarray, K: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) camera-frame points -> (N, 2) float pixel coords (u, v) and (N,) depth z."""
    z = points[:, 2]
    u = points[:, 0] / z * K.fx + K.cx
    v = points[:, 1] / z * K.fy + K.cy
    return np.stack([u, v], axis=-1), z
