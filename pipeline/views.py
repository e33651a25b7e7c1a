"""The admissible viewpoint region and candidate sampling (shared by render, samples, evaluate).

Positions are spherical about the object centre: azimuth about world z, measured from the -y
axis (straight out of the compartment's opening), positive toward +x; elevation above the
horizontal; distance in metres.  Side views only: ``views.elevation_deg`` is capped well below
vertical by the config, so a top-down view never occurs.  Positions inside a wall or whose sight
line a wall blocks are rejected and redrawn.
"""

from __future__ import annotations

import numpy as np

from pipeline.config import ViewsConfig
from pipeline.errors import MvpError
from pipeline.geometry import look_at, matrix_to_quat
from pipeline.sim.layout import Layout


def spherical_to_offset(az: np.ndarray, el: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Angles in rad, distance in m -> (K, 3) offsets from the object centre, world frame."""
    az, el, dist = np.broadcast_arrays(az, el, dist)
    return np.stack(
        [dist * np.sin(az) * np.cos(el), -dist * np.cos(az) * np.cos(el), dist * np.sin(el)],
        axis=-1,
    )


def offset_to_spherical(offset: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`spherical_to_offset`."""
    offset = np.atleast_2d(offset)
    dist = np.linalg.norm(offset, axis=-1)
    el = np.arcsin(np.clip(offset[:, 2] / np.maximum(dist, 1e-12), -1, 1))
    az = np.arctan2(offset[:, 0], -offset[:, 1])
    return az, el, dist


def admissible(
    positions: np.ndarray, center: np.ndarray, cfg: ViewsConfig, layout: Layout, tol: float = 1e-6
) -> np.ndarray:
    """(K,) bool: inside the angular/distance ranges and with a clear sight line to ``center``."""
    az, el, dist = offset_to_spherical(np.atleast_2d(positions) - center)
    a0, a1 = np.radians(cfg.azimuth_deg)
    e0, e1 = np.radians(cfg.elevation_deg)
    d0, d1 = cfg.distance_m
    ok = (az >= a0 - tol) & (az <= a1 + tol) & (el >= e0 - tol) & (el <= e1 + tol)
    ok &= (dist >= d0 - tol) & (dist <= d1 + tol)
    return ok & layout.sight_clear(np.atleast_2d(positions), center)


def sample_positions(
    n: int, center: np.ndarray, cfg: ViewsConfig, layout: Layout, rng: np.random.Generator
) -> np.ndarray:
    """(n, 3) admissible camera positions around ``center`` (world), uniform over the region.

    Elevation is drawn uniform in sin(el) so positions are uniform on the sphere band.  Raises
    :class:`MvpError` when the region is empty or almost always blocked by the walls.
    """
    a0, a1 = np.radians(cfg.azimuth_deg)
    e0, e1 = np.radians(cfg.elevation_deg)
    d0, d1 = cfg.distance_m
    out: list[np.ndarray] = []
    have = 0
    drawn = 0
    budget = max(n, 1) * cfg.max_tries
    while have < n:
        m = max(64, 2 * (n - have))
        az = rng.uniform(a0, a1, m)
        el = np.arcsin(rng.uniform(np.sin(e0), np.sin(e1), m))
        dist = rng.uniform(d0, d1, m)
        pos = center + spherical_to_offset(az, el, dist)
        keep = pos[layout.sight_clear(pos, center)]
        out.append(keep)
        have += len(keep)
        drawn += m
        if have < n and drawn >= budget:
            raise MvpError(
                f"views: only {have} of {drawn} drawn viewpoints see the object past the "
                "compartment walls; widen views.azimuth_deg/elevation_deg/distance_m or move the "
                "object nearer the opening (scene.object_setback_m)"
            )
    return np.concatenate(out)[:n]


def camera_poses(positions: np.ndarray, center: np.ndarray) -> np.ndarray:
    """(K, 7) OpenCV camera poses at ``positions`` looking at ``center`` with no roll."""
    R = look_at(positions, np.broadcast_to(center, positions.shape))
    return np.concatenate([positions, matrix_to_quat(R)], axis=-1)


def perturb_orientation(quat: np.ndarray, max_deg: float, rng: np.random.Generator) -> np.ndarray:
    """Random minor orientation offset (paper: "random minor offsets"), at most ``max_deg``."""
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(max_deg) * rng.uniform(0, 1)
    base = Rotation.from_quat(quat, scalar_first=True)
    out = (base * Rotation.from_rotvec(axis * angle)).as_quat(scalar_first=True)
    return out if out[0] >= 0 else -out
