"""Break ties among each object's best views toward the generic view (docs/physics_labels.md).

A physics score is the share of a few grasps that lift the object, so several views of an
object often share its best score; ``mvp optimum`` with ``optimum.top_m <= 4`` takes the first
of them by view index.  This script takes, among the tied best views, the one nearest the
frontal-high view (``--azimuth``, ``--elevation``, in the world at the object's canonical pose)
and writes a copy of ``optima.json`` with that view as each object's label.  ``--tolerance T``
counts as tied every ranked view scoring at least the best score − T (one grasp in ten: 0.1).  Objects whose
label is a DBSCAN cluster (``cluster_size`` > 1) are copied unchanged.

    python scripts/generic_tie_break.py --scores S/scores --optima S/optima.json --out OUT.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402


def sphere_angle_deg(az: np.ndarray, el: np.ndarray, az0: float, el0: float) -> np.ndarray:
    """Great-circle angle (deg) between directions (az, el) and (az0, el0), all in degrees."""
    a, e = np.radians(az), np.radians(el)
    a0, e0 = np.radians(az0), np.radians(el0)
    c = np.sin(e) * np.sin(e0) + np.cos(e) * np.cos(e0) * np.cos(a - a0)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def tie_break(
    optima: dict,
    scores: dict[str, np.ndarray],
    poses: dict[str, np.ndarray],
    az0: float,
    el0: float,
    tolerance: float = 0.0,
) -> tuple[dict, int]:
    """(new optima, objects whose label changed)."""
    from pipeline.geometry import quat_to_matrix
    from pipeline.views import offset_to_spherical

    out, changed = {}, 0
    for oid, rec in optima.items():
        rec = dict(rec)
        out[oid] = rec
        if rec.get("position") is None or rec.get("cluster_size", 1) > 1 or "ranked" not in rec:
            continue
        agg = scores[oid]
        views = np.asarray(rec["ranked"]["views"], dtype=np.int64)
        pos = np.asarray(rec["ranked"]["positions"], dtype=np.float64)
        tied = agg[views] >= agg.max() - tolerance - 1e-9  # scores are means of 1/top_n steps
        if tied.sum() < 2:
            continue
        R = quat_to_matrix(poses[oid][3:])
        world = pos[tied] @ R.T
        az, el, _ = offset_to_spherical(world)
        pick = int(np.argmin(sphere_angle_deg(np.degrees(az), np.degrees(el), az0, el0)))
        k = int(views[tied][pick])
        if k != rec["best_view"]:
            changed += 1
        rec.update(best_view=k, cluster_views=[k], position=pos[tied][pick].tolist())
    return out, changed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--views", type=Path, default=Path("data/views"))
    ap.add_argument("--scores", type=Path, required=True)
    ap.add_argument("--optima", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--azimuth", type=float, default=0.0, help="generic view's azimuth, deg")
    ap.add_argument("--elevation", type=float, default=45.0, help="generic view's elevation, deg")
    ap.add_argument(
        "--tolerance", type=float, default=0.0, help="views within this of the best score tie"
    )
    a = ap.parse_args()
    try:
        from pipeline.scoring import read_scores
        from scripts.optima_directions import canonical_poses

        optima = json.loads(a.optima.read_text())
        ids = sorted(optima)
        poses = canonical_poses(a.views, ids)
        scores = {oid: read_scores(a.scores, oid)["aggregate"] for oid in ids}
        if a.tolerance < 0:
            raise MvpError(f"--tolerance {a.tolerance}: give a score difference >= 0")
        out, changed = tie_break(optima, scores, poses, a.azimuth, a.elevation, a.tolerance)
    except (MvpError, OSError, json.JSONDecodeError) as err:
        sys.exit(f"error: {err}")
    a.out.write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    print(
        f"{changed} of {len(out)} labels moved to the view within {a.tolerance:g} of the best "
        f"score nearest ({a.azimuth:g}°, "
        f"{a.elevation:g}°) -> {a.out}"
    )


if __name__ == "__main__":
    main()
