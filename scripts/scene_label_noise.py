"""How much of a per-scene label is the quality function's own noise (docs/scene_labels.md).

For the first ``--scenes`` training samples of a store, rebuild the sample's scene (its object,
scale level and pose; samples drawn on a later attempt are skipped), draw ``--views`` fresh
admissible candidates, and score every candidate twice with independent quality draws, as
``samples.label: scene`` and the evaluation's oracle score them. Prints, as JSON, how often the
two scorings choose the same view, their median rank correlation, and the median gap between
the best and second-best score.

    python scripts/scene_label_noise.py --store data/samples.zarr --params params.yaml
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", required=True, help="a samples store from mvp samples")
    ap.add_argument("--params", default="params.yaml", help="the params it was made with")
    ap.add_argument("--scenes", type=int, default=80)
    ap.add_argument("--views", type=int, default=16)
    args = ap.parse_args(argv)

    from pipeline.isa import pin_isa

    pin_isa()
    import zarr
    from scipy.stats import spearmanr

    from pipeline.config import load_params
    from pipeline.dataset.samples import Pool, split_indices
    from pipeline.quality import get_quality, mean_quality
    from pipeline.rng import Stream, item_rng
    from pipeline.sim.layout import Layout
    from pipeline.views import camera_poses, sample_positions

    params = load_params(args.params)
    root = zarr.open_group(args.store, mode="r")
    pool = Pool(params, list(root.attrs["object_ids"]))
    lay = Layout.from_config(params.scene)
    quality = get_quality(params.scoring.quality, params)
    g = root["train"]
    index_of = split_indices(params)["train"]
    agree, rho, gap = [], [], []
    for k in range(min(args.scenes, g["obj_pose"].shape[0])):
        pose, j = g["obj_pose"][k].astype(np.float64), int(g["object_index"][k])
        r0 = item_rng(params.seed, Stream.SAMPLES, int(index_of[k]), 0)
        if int(r0.integers(len(pool.objects))) != j:
            continue  # accepted on a later attempt: its scale level is not this draw's
        s_i = int(r0.integers(len(pool.levels)))
        body = pool.body_of[(j, s_i)]
        pool.place({body: pose})
        centre = pose[:3]
        rng = item_rng(params.seed, "scene-label-noise", k)
        cams = camera_poses(sample_positions(args.views, centre, params.views, lay, rng), centre)
        scores = np.zeros((2, len(cams)))
        for v, cam in enumerate(cams):
            view = pool.candidate_view(
                params, body, pool.objects[j], pool.levels[s_i], pose, cam, v
            )
            for r in range(2):
                q_rng = item_rng(params.seed, "scene-label-noise", k, v, r)
                scores[r, v] = mean_quality(quality, view, q_rng, params.scoring)
        agree.append(int(np.argmax(scores[0]) == np.argmax(scores[1])))
        rho.append(spearmanr(scores[0], scores[1]).statistic)
        top = np.sort(scores[0])
        gap.append(top[-1] - top[-2])
    out = {
        "scenes": len(agree),
        "views": args.views,
        "same_choice": float(np.mean(agree)),
        "median_rank_correlation": float(np.nanmedian(rho)),
        "median_best_minus_second": float(np.median(gap)),
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
