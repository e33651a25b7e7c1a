"""View quality ``contact_graspnet``: the paper's recipe with a learned detector.

The paper scores each candidate view with a learned grasp detector (Economic Grasp): the mean of
the top-10 grasp confidences, averaged over repeated detections.  This is that recipe with
Contact-GraspNet's published Panda weights (:mod:`pipeline.grasps.contact_graspnet`, the optional
``cgn`` extra): ``scoring.repeats`` detections on the stored view's cloud (target + nearby
scene points, camera frame, with the view's camera pose and table plane), each scoring the mean
of its ``scoring.top_k`` best confidences among the target grasps that clear the cloud and the
table (missing grasps count 0).  Repeats differ by the network's farthest-point sampling.
"""

from __future__ import annotations

import numpy as np

from pipeline.config import ScoringConfig
from pipeline.grasps.contact_graspnet import detect_cloud
from pipeline.quality import StoredView
from pipeline.quality.grasp import top_k_mean


def contact_graspnet_quality(
    view: StoredView, rng: np.random.Generator, cfg: ScoringConfig
) -> np.ndarray:
    """(cfg.repeats,) top-k mean Contact-GraspNet confidences on the target, in [0, 1]."""
    obj = np.asarray(view.obj_points, dtype=np.float32).reshape(-1, 3)
    scene = np.asarray(view.scene_points, dtype=np.float32).reshape(-1, 3)
    points = np.concatenate([obj, scene])
    mask = np.zeros(len(points), dtype=bool)
    mask[: len(obj)] = True
    out = np.zeros(cfg.repeats)
    for r in range(cfg.repeats):
        g = detect_cloud(points, mask, view.cam_pose, rng, view.table_plane())
        out[r] = top_k_mean(g.scores, cfg.top_k)
    return out
