"""The pinhole camera: intrinsics from MuJoCo's vertical FOV, back-projection, projection.

MuJoCo renders with square pixels and the principal point at the image centre; pixel (u, v)
covers [u, u+1) x [v, v+1), so its centre sits at u + 0.5: with ``cx = W/2 - 0.5`` integer pixel
indices back-project exactly.  Points are in the OpenCV camera frame (x right, y down, z fwd).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from pipeline.config import CameraConfig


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


def backproject(depth: np.ndarray, K: Intrinsics, mask: np.ndarray | None = None) -> np.ndarray:
    """depth (H, W) metric z-depth, metres -> (N, 3) f4 camera-frame points of ``mask`` pixels.

    Rows follow the mask's row-major pixel order (deterministic).
    """
    if mask is None:
        mask = np.isfinite(depth) & (depth > 0)
    v, u = np.nonzero(mask)
    z = depth[v, u].astype(np.float64)
    x = (u - K.cx) / K.fx * z
    y = (v - K.cy) / K.fy * z
    return np.stack([x, y, z], axis=-1).astype(np.float32)


def project(points: np.ndarray, K: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) camera-frame points -> (N, 2) float pixel coords (u, v) and (N,) depth z."""
    z = points[:, 2]
    u = points[:, 0] / z * K.fx + K.cx
    v = points[:, 1] / z * K.fy + K.cy
    return np.stack([u, v], axis=-1), z
