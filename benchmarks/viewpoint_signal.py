"""Viewpoint signal of the scores (issue 3): ``python benchmarks/viewpoint_signal.py [--views V] [--scores S]``.

Per object: best / median view score (target: median over objects >= 1.5) and the share of the
``optimum.top_m`` best views that fall in the largest DBSCAN cluster.  Last line: JSON.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline import bench
from pipeline.config import load_params
from pipeline.optimum import find_optimum, positions_in_object
from pipeline.scoring import load_object, object_ids, open_views, read_scores


def main(views_dir: str = "data/views", scores_dir: str = "data/scores") -> dict:
    cfg = load_params("params.yaml").optimum if Path("params.yaml").is_file() else None
    if cfg is None:
        from pipeline.config import OptimumConfig

        cfg = OptimumConfig()
    views = open_views(views_dir)
    ratios, shares, status = [], [], {}
    for oid in object_ids(views):
        data = load_object(views[oid], f"{views_dir}/{oid}")
        agg = read_scores(scores_dir, oid)["aggregate"]
        med = float(np.median(agg))
        ratio = float(agg.max() / med) if med > 0 else (float("inf") if agg.max() > 0 else 0.0)
        pos = positions_in_object(data["cam_pose"], np.asarray(data["attrs"]["obj_pose"]))
        rec = find_optimum(pos, agg, data["obj_count"] > 0, cfg)
        status[rec["status"]] = status.get(rec["status"], 0) + 1
        share = rec["cluster_size"] / rec["top_m"] if rec["top_m"] else 0.0
        ratios.append(ratio)
        shares.append(share)
        print(f"{oid}  best/median {ratio:7.2f}  cluster share {share:5.2f}  {rec['status']}")
    r = np.array(ratios)
    finite = r[np.isfinite(r) & (r > 0)]
    return {
        "objects": len(ratios),
        "median_best_over_median": float(np.median(r)) if len(r) else None,
        "median_best_over_median_finite": float(np.median(finite)) if len(finite) else None,
        "objects_zero_median": int(np.sum(~np.isfinite(r))),
        "objects_all_zero": int(np.sum(r == 0)),
        "median_cluster_share": float(np.median(shares)) if shares else None,
        "status": status,
    }


if __name__ == "__main__":
    ap = bench.parser(__doc__)
    ap.add_argument("--views", default="data/views", help="views store from `mvp render`")
    ap.add_argument("--scores", default="data/scores", help="scores store from `mvp score`")
    a = ap.parse_args()
    bench.emit(main(a.views, a.scores))
