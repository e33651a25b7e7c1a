"""The default view quality ``grasp`` (paper §III-A-1): grasp detections on the view's cloud.

``scoring.repeats`` detections per view (paper 5) with the antipodal detector; each repeat
scores the mean of its ``scoring.top_k`` best grasp scores (paper 10), missing grasps counting
0, so a view that affords fewer than top_k feasible grasps scores lower.  A view where the object
is not seen scores 0 for every repeat.
"""

from __future__ import annotations

import numpy as np

from pipeline.config import ScoringConfig
from pipeline.grasps import antipodal
from pipeline.quality import StoredView


def top_k_mean(scores: np.ndarray, k: int) -> float:
    """Mean of the k best of ``scores`` (sorted or not), zero-padded to k."""
    best = np.sort(np.asarray(scores, dtype=np.float64))[::-1][:k]
    return float(best.sum() / k)


def grasp_quality(view: StoredView, rng: np.random.Generator, cfg: ScoringConfig) -> np.ndarray:
    """(cfg.repeats,) top-k mean antipodal grasp scores of one view, in [0, 1]."""
    obs = antipodal.prepare(view.obj_points, view.scene_points, view.table_plane())
    out = np.zeros(cfg.repeats)
    for r in range(cfg.repeats):
        out[r] = top_k_mean(antipodal.detect_observation(obs, rng, cfg).scores, cfg.top_k)
    return out
