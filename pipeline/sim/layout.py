"""Scene layout as plain numbers, shared by the MuJoCo scene builder and the viewpoint sampler.

World frame: z up, table top at ``z = scene.table_height_m``.  The compartment (a cabinet cell)
stands on the table with its open front in the plane ``y = 0`` facing -y; its inner volume is
``|x| <= W/2, 0 <= y <= D, table_z <= z <= table_z + H``.  The object stands at
``(0, setback, table_z + rest height)``.  Azimuth 0 looks straight in through the opening.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.config import SceneConfig


@dataclass(frozen=True)
class Layout:
    variant: str
    table_z: float
    width: float
    depth: float
    height: float
    wall: float
    setback: float

    @staticmethod
    def from_config(cfg: SceneConfig) -> Layout:
        return Layout(
            variant=cfg.variant,
            table_z=cfg.table_height_m,
            width=cfg.compartment_width_m,
            depth=cfg.compartment_depth_m,
            height=cfg.compartment_height_m,
            wall=cfg.wall_thickness_m,
            setback=cfg.object_setback_m,
        )

    @property
    def enclosed(self) -> bool:
        return self.variant == "cabinet"

    def object_xy(self) -> np.ndarray:
        return np.array([0.0, self.setback])

    def wall_boxes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(centre, half extents) of back wall, side walls and ceiling, world frame."""
        if not self.enclosed:
            return []
        W, D, H, t, z0 = self.width, self.depth, self.height, self.wall, self.table_z
        return [
            (np.array([0.0, D + t / 2, z0 + H / 2]), np.array([W / 2 + t, t / 2, H / 2])),
            (np.array([-(W / 2 + t / 2), D / 2, z0 + H / 2]), np.array([t / 2, D / 2, H / 2])),
            (np.array([W / 2 + t / 2, D / 2, z0 + H / 2]), np.array([t / 2, D / 2, H / 2])),
            (np.array([0.0, D / 2, z0 + H + t / 2]), np.array([W / 2 + t, D / 2 + t / 2, t / 2])),
        ]

    def sight_clear(self, eye: np.ndarray, target: np.ndarray, margin: float = 0.015) -> np.ndarray:
        """Whether each camera position sees ``target`` without a wall in between.

        eye: (K, 3) world; target: (3,) world.  For the cabinet the camera must stand in front of
        the opening (y < -margin) and the sight line must cross the plane y = 0 inside the opening
        shrunk by ``margin``; always the camera stays above the table.
        """
        eye = np.atleast_2d(eye)
        ok = eye[:, 2] > self.table_z + margin
        if not self.enclosed:
            return ok
        ok &= eye[:, 1] < -margin
        s = (0.0 - eye[:, 1]) / (target[1] - eye[:, 1])  # fraction of the way to the opening
        cross = eye + s[:, None] * (target - eye)
        ok &= np.abs(cross[:, 0]) <= self.width / 2 - margin
        ok &= cross[:, 2] <= self.table_z + self.height - margin
        return ok
