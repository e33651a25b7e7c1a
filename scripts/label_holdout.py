"""Is an object's label view the best estimate its scores allow? A held-out test of the optimum.

The optimum stage labels each object with its best-scoring candidate view (``optimum.top_m``
<= 4, docs/results.md "Best-view labels"). With ``scoring.repeats`` >= 2 independent
detections per view, a choice can be judged on scores it did not see: choose a view from one
repeat, read its score in another, and swap (every ordered pair of repeats). A best view
picked from noisy scores is biased towards its own noise (the winner's curse); smoothing the
scores over the view sphere before the arg-max trades that bias for a blur of the peak. This
script measures which wins on the committed render and scores:

- ``best``: the arg-max of one repeat's scores (today's label);
- ``smooth_<s>``: the arg-max after a Gaussian kernel over the angle between view directions
  from the object (standard deviation ``s`` degrees);
- ``best_of_<n>``: the arg-max among the first ``n`` candidates only (``--counts``: would
  more candidates than the render's find better views?);
- ``other_best``: the held-out repeat's own maximum (no estimator reaches it);
- ``mean``: the held-out repeat's mean over the views (a random view).

Objects are the unit: each object's held-out scores are averaged over its repeat pairs, and
each ``smooth_<s> - best`` difference has a 95 % interval over objects (normal, paired).

    python scripts/label_holdout.py --views data/views --scores data/scores
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def view_angles(positions: np.ndarray) -> np.ndarray:
    """(K, 3) camera positions in the object frame -> (K, K) angles between their directions
    from the object (degrees)."""
    u = np.asarray(positions, dtype=np.float64)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(u @ u.T, -1.0, 1.0)))


def held_out(
    positions: np.ndarray,
    raw: np.ndarray,
    sigmas_deg: list[float],
    counts: tuple[int, ...] = (),
) -> dict[str, float]:
    """One object's held-out scores, averaged over every ordered pair of repeats.

    positions: (K, 3) object frame; raw: (K, R) scores of R >= 2 independent repeats;
    counts: candidate counts n < K for ``best_of_<n>``."""
    raw = np.asarray(raw, dtype=np.float64)
    if raw.ndim != 2 or raw.shape[1] < 2 or raw.shape[0] != len(positions):
        raise ValueError(f"need (K, R >= 2) repeat scores for K={len(positions)}, got {raw.shape}")
    ang = view_angles(positions)
    kernels = {s: np.exp(-0.5 * (ang / s) ** 2) for s in sigmas_deg}
    out: dict[str, list[float]] = {"best": [], "other_best": [], "mean": []}
    out.update({f"smooth_{s:g}": [] for s in sigmas_deg})
    counts = tuple(c for c in counts if 0 < c < len(raw))
    out.update({f"best_of_{c}": [] for c in counts})
    n = raw.shape[1]
    for a in range(n):
        for b in range(n):
            if a == b:
                continue
            chosen, judge = raw[:, a], raw[:, b]
            out["best"].append(judge[int(np.argmax(chosen))])
            for s, w in kernels.items():
                out[f"smooth_{s:g}"].append(judge[int(np.argmax(w @ chosen / w.sum(1)))])
            for c in counts:
                out[f"best_of_{c}"].append(judge[int(np.argmax(chosen[:c]))])
            out["other_best"].append(judge.max())
            out["mean"].append(judge.mean())
    return {k: float(np.mean(v)) for k, v in out.items()}


def summarise(rows: list[dict[str, float]], groups: list[str]) -> dict:
    """Per group (and ``all``): each estimator's mean held-out score over objects, and each
    ``smooth_<s> - best`` and ``best - best_of_<n>`` difference with its paired 95 % interval
    over objects."""
    keys = list(rows[0])
    g = np.asarray(groups)
    summary: dict = {}
    for name in ["all", *sorted(set(groups))]:
        sel = np.ones(len(rows), bool) if name == "all" else g == name
        table = {k: np.asarray([r[k] for r, s in zip(rows, sel, strict=True) if s]) for k in keys}
        res: dict = {"objects": int(sel.sum())}
        res.update({k: round(float(v.mean()), 4) for k, v in table.items()})
        for k in keys:
            if k.startswith("smooth_"):
                diff, d = f"{k}_minus_best", table[k] - table["best"]
            elif k.startswith("best_of_"):
                diff, d = f"best_minus_{k}", table["best"] - table[k]
            else:
                continue
            half = 1.96 * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
            res[diff] = [round(float(d.mean() + x), 4) for x in (-half, 0, half)]
        summary[name] = res
    return summary


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=Path, default=Path("data/views"), help="mvp render's output")
    ap.add_argument("--scores", type=Path, default=Path("data/scores"), help="mvp score's output")
    ap.add_argument("--sigmas", default="6,10,15", help="kernel widths in degrees, comma-separated")
    ap.add_argument("--counts", default="16,32,64", help="candidate counts for best_of_<n>")
    args = ap.parse_args(argv)
    import zarr

    from pipeline.optimum import positions_in_object

    sigmas = [float(s) for s in args.sigmas.split(",") if s.strip()]
    counts = tuple(int(c) for c in args.counts.split(",") if c.strip())
    rows, groups = [], []
    for d in sorted(p for p in args.views.iterdir() if p.is_dir()):
        view = zarr.open_group(str(d), mode="r")
        raw = zarr.open_group(str(args.scores / d.name), mode="r")["raw"][:]
        if raw.ndim != 2 or raw.shape[1] < 2:
            raise SystemExit(
                f"{args.scores / d.name}: {raw.shape[-1] if raw.ndim == 2 else 1} scoring "
                "repeat(s); a held-out test needs scoring.repeats >= 2"
            )
        cams = view["cam_pose"][:]
        n = len(cams)
        if "view_yaw" in view:  # several render.yaws_deg: the canonical yaw's views come first
            yaw = view["view_yaw"][:]
            n = int(np.sum(yaw == yaw[0]))
        pos = positions_in_object(cams[:n], np.asarray(view.attrs["obj_pose"]))
        rows.append(held_out(pos, raw[:n], sigmas, counts))
        groups.append(str(view.attrs["group"]))
    if not rows:
        raise SystemExit(f"{args.views}: no rendered objects")
    summary = summarise(rows, groups)
    print(json.dumps(summary, indent=1))
    return summary


if __name__ == "__main__":
    main()
