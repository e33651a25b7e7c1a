"""Cheaper yaw-bin designs from one rich render, without re-rendering or re-scoring.

Reads views rendered at several ``render.yaws_deg`` and their scores, and writes the optima a
sparser design would give: only some of the yaw bins (``--yaws``), and / or only the first
``--views`` views of each bin (a uniform subsample: the views of a bin are drawn independently).
The result is an ``optima.json`` for ``mvp results --optima ... --methods initial,label,label_yaw``,
so several designs can be compared on the same trials (docs/yaw_labels.md)::

    python scripts/yaw_bin_variants.py --views-dir V --scores S --params P \\
        --yaws=-30,0,30 --views 64 --out optima_3x64.json
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.config import load_params  # noqa: E402
from pipeline.dataset.schema import VIEW_YAW  # noqa: E402
from pipeline.errors import MvpError  # noqa: E402
from pipeline.io import write_json  # noqa: E402
from pipeline.optimum import bin_optimum, with_yaw_bins  # noqa: E402
from pipeline.scoring import (  # noqa: E402
    load_object,
    object_ids,
    open_views,
    read_scores,
    view_obj_poses,
)


def variant(views_dir: Path, scores_dir: Path, params: Path, yaws: list[float], n: int | None):
    cfg = load_params(params).optimum
    views = open_views(views_dir)
    out = {}
    for oid in object_ids(views):
        data = load_object(views[oid], f"{views_dir}/{oid}")
        if VIEW_YAW not in data:
            raise MvpError(f"{views_dir}/{oid}: rendered at one yaw only; nothing to subsample")
        agg = read_scores(scores_dir, oid)["aggregate"]
        poses = view_obj_poses(data, oid)
        bins = []
        for y in sorted(yaws):
            idx = np.flatnonzero(np.isclose(data[VIEW_YAW], np.radians(y)))
            if len(idx) == 0:
                raise MvpError(f"--yaws: {y} deg was not rendered in {views_dir}")
            visible = data["obj_count"] > 0
            bins.append(bin_optimum(data["cam_pose"], poses, agg, visible, idx[:n], y, cfg))
        out[oid] = with_yaw_bins(bins, min(range(len(bins)), key=lambda i: abs(bins[i]["yaw_deg"])))
    return out


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--views-dir", type=Path, required=True)
    ap.add_argument("--scores", type=Path, required=True)
    ap.add_argument("--params", type=Path, required=True)
    ap.add_argument("--yaws", required=True, help="comma-separated yaws (deg) to keep")
    ap.add_argument("--views", type=int, default=None, help="first N views of each bin")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    yaws = [float(v) for v in a.yaws.split(",")]
    write_json(a.out, variant(a.views_dir, a.scores, a.params, yaws, a.views))
    print(f"{a.out}: bins {yaws}, {a.views or 'all'} views each")


if __name__ == "__main__":
    main()
