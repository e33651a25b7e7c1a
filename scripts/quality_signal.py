"""How much viewpoint signal a quality function gives, beside the stored scores.

For a few objects of ``data/views`` it scores every ``--stride``-th candidate view with
``--quality`` (the score stage's code and per-view streams, so the numbers are the ones
``dvc exp run -S scoring.quality=...`` would store) and prints, per object and overall, the best ÷
median score (the viewpoint signal the optimum extraction works from) for that function and for
``data/scores`` (the committed quality, usually ``grasp``), and the Spearman correlation between
the two on the same views.

    python scripts/quality_signal.py --quality contact_graspnet --objects 4 --stride 4
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import zarr
from scipy.stats import spearmanr

from pipeline.config import load_params
from pipeline.quality import check_scores, get_quality
from pipeline.rng import view_rng
from pipeline.scoring import load_object, object_ids, open_views, view_observation


def ratio(x: np.ndarray) -> float:
    med = float(np.median(x))
    return float(np.max(x)) / med if med > 0 else float("inf")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quality", default="contact_graspnet")
    ap.add_argument("--views", type=Path, default=Path("data/views"))
    ap.add_argument("--scores", type=Path, default=Path("data/scores"))
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--objects", type=int, default=4, help="objects, spread over the catalog")
    ap.add_argument("--stride", type=int, default=4, help="score every n-th view")
    a = ap.parse_args()
    p = load_params(a.params)
    cfg = p.scoring.model_copy(update={"quality": a.quality})
    fn = get_quality(cfg.quality, p.model_copy(update={"scoring": cfg}))
    views = open_views(a.views)
    ids = object_ids(views)
    pick = [ids[i] for i in np.linspace(0, len(ids) - 1, a.objects).round().astype(int)]
    stored = zarr.open_group(str(a.scores), mode="r")
    new_all, old_all = [], []
    t = time.perf_counter()
    n = 0
    print(f"| object | views | {a.quality} best÷median | stored best÷median | Spearman |")
    print("|---|---|---|---|---|")
    for oid in pick:
        data = load_object(views[oid], f"{a.views}/{oid}")
        ks = range(0, data["cam_pose"].shape[0], a.stride)
        new = np.array(
            [
                check_scores(
                    fn(view_observation(data, oid, k, None), view_rng(p.seed, oid, k), cfg),
                    view_observation(data, oid, k, None),
                    cfg,
                ).mean()
                for k in ks
            ]
        )
        old = np.asarray(stored[oid]["aggregate"][:])[list(ks)]
        n += len(new)
        rho = spearmanr(new, old).statistic if np.ptp(new) > 0 and np.ptp(old) > 0 else np.nan
        print(f"| {oid} | {len(new)} | {ratio(new):.2f} | {ratio(old):.2f} | {rho:.2f} |")
        new_all.append(new)
        old_all.append(old)
    dt = time.perf_counter() - t
    print(
        f"\nmedian over objects: {a.quality} best÷median "
        f"{np.median([ratio(x) for x in new_all]):.2f}, stored "
        f"{np.median([ratio(x) for x in old_all]):.2f}; pooled Spearman "
        f"{spearmanr(np.concatenate(new_all), np.concatenate(old_all)).statistic:.2f}; "
        f"{dt / n:.2f} s per view ({cfg.repeats} repeats, one process)"
    )


if __name__ == "__main__":
    main()
