"""A copy of a scores store with each object's ``aggregate`` rewritten: the shared writer of
scripts/smooth_scores.py and scripts/noisy_scores.py (docs/physics_labels.md,
docs/label_neighbourhood.md).  ``raw`` is copied unchanged; the copy is written atomically, so
a failure leaves nothing at ``out``; feed it to ``mvp optimum --scores``."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# (object id, its views' arrays from load_object, its scores {raw, aggregate}) -> (K,) aggregate
Transform = Callable[[str, dict[str, Any], dict[str, np.ndarray]], np.ndarray]


def yaw_groups(data: dict[str, Any], k: int) -> list[np.ndarray]:
    """Indices of an object's ``k`` views per rendered yaw (one group without
    ``render.yaws_deg``), in yaw order."""
    from pipeline.dataset.schema import VIEW_YAW

    yaws = data.get(VIEW_YAW, np.zeros(k))
    return [np.flatnonzero(yaws == y) for y in np.unique(yaws)]


def copy_scores(
    views_dir: Path, scores_dir: Path, out: Path, attrs: dict[str, Any], transform: Transform
) -> list[str]:
    """Write ``scores_dir``'s copy to ``out`` with ``transform``'s aggregate for every object of
    ``views_dir`` and ``attrs`` added to the root's; returns the object ids."""
    import zarr

    from pipeline.io import atomic_dir
    from pipeline.scoring import SCORE_ARRAYS, load_object, object_ids, open_views, read_scores

    views = open_views(views_dir)
    ids = object_ids(views)
    src = zarr.open_group(str(scores_dir), mode="r")
    with atomic_dir(out) as tmp:
        root = zarr.open_group(str(tmp), mode="w")
        root.attrs.update({**dict(src.attrs), **attrs})
        for oid in ids:
            data = load_object(views[oid], f"{views_dir}/{oid}")
            s = read_scores(scores_dir, oid)
            agg = transform(oid, data, s)
            g = root.create_group(oid)
            for name, arr in zip(SCORE_ARRAYS, (s["raw"], agg), strict=True):
                g.create_array(name, shape=arr.shape, dtype="f8", chunks=arr.shape)[...] = arr
    return ids
