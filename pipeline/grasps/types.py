"""The result type every grasp detector returns (antipodal, TSDF, user-supplied)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Grasps:
    """Grasp candidates sorted by score, best first.

    poses:  (G, 4, 4) float64, grasp frame (see ``pipeline.grasps.gripper``) in the camera frame
    widths: (G,) float64, opening at contact, metres (<= gripper.MAX_OPENING_M)
    scores: (G,) float64 in [0, 1]
    """

    poses: np.ndarray
    widths: np.ndarray
    scores: np.ndarray

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    @staticmethod
    def empty() -> Grasps:
        return Grasps(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0))

    def sorted(self) -> Grasps:
        order = np.argsort(-self.scores, kind="stable")
        return Grasps(self.poses[order], self.widths[order], self.scores[order])
