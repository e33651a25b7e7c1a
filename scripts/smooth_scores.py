"""Weight each view's score by its neighbours' (docs/physics_labels.md, session 42).

A physics score is the share of ten grasps that lift the object, so the best of an object's
128 views is partly the luckiest.  This script writes a copy of a scores store whose
``aggregate`` is a Gaussian kernel average over the object's views::

    s'_k = sum_j w_kj s_j / sum_j w_kj,   w_kj = exp(-(d_kj / sigma)^2 / 2)

with d the distance between the views' camera positions in the object frame and sigma
``--factor`` times the object's median nearest-neighbour distance between views.  ``raw`` is
copied unchanged.  Feed the copy to ``mvp optimum --scores``.  Views rendered at several yaws
(``render.yaws_deg``) are smoothed within each yaw.

    python scripts/smooth_scores.py --scores S/scores --out S/smoothed --factor 1
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402


def smooth(positions: np.ndarray, scores: np.ndarray, factor: float) -> tuple[np.ndarray, float]:
    """(smoothed (K,) scores, sigma in metres) of one object's (K, 3) view positions."""
    if len(scores) < 2:
        return scores.astype(np.float64), 0.0
    d = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    sigma = factor * float(np.median(np.sort(d, axis=1)[:, 1]))
    if sigma <= 0:
        raise MvpError("views share one camera position: no neighbour distance to smooth over")
    w = np.exp(-0.5 * (d / sigma) ** 2)
    return (w @ scores) / w.sum(axis=1), sigma


def main() -> None:
    from pipeline.optimum import positions_in_object
    from pipeline.scoring import view_obj_poses
    from scripts.score_copy import copy_scores, yaw_groups

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--views", type=Path, default=Path("data/views"))
    ap.add_argument("--scores", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--factor", type=float, default=1.0, help="sigma / median NN distance")
    a = ap.parse_args()
    sigmas: list[float] = []

    def smoothed(oid: str, data: dict, s: dict) -> np.ndarray:
        poses = view_obj_poses(data, oid)
        agg = np.empty_like(s["aggregate"])
        for idx in yaw_groups(data, len(poses)):
            pos = positions_in_object(data["cam_pose"][idx], poses[idx[0]])
            agg[idx], sigma = smooth(pos, s["aggregate"][idx], a.factor)
            sigmas.append(sigma)
        return agg

    try:
        if a.factor <= 0:
            raise MvpError(f"--factor {a.factor}: give a bandwidth factor > 0")
        ids = copy_scores(a.views, a.scores, a.out, {"smoothed_factor": a.factor}, smoothed)
    except (MvpError, OSError) as err:
        sys.exit(f"error: {err}")
    print(f"{len(ids)} objects smoothed, median sigma {np.median(sigmas) * 100:.1f} cm -> {a.out}")


if __name__ == "__main__":
    main()
