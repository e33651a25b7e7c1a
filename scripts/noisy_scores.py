"""Add luck the observation does not show to a scores store (docs/label_neighbourhood.md).

The network on `grasp` labels misses them at no more cost than the label's neighbourhood
allows, and less than a random miss of its size; the networks on physics labels miss at the
cost of a random miss. One explanation: a `grasp` score is a function of the cloud the network
sees, a physics score also carries the luck of ten grasps. Within an object the physics
scores' two repeats correlate at r = 0.33 (median over the default's 83 objects), so their
mean holds about half signal, half noise; the `grasp` scores' repeats correlate at 0.81.
The script prints its input's figure.

This script writes a copy of a scores store whose ``aggregate`` has Gaussian noise added,
with standard deviation ``--noise`` times the object's standard deviation of ``aggregate``
over its views (within each yaw, for views rendered at several ``render.yaws_deg``), drawn from
a generator keyed by (``--seed``, object id).  ``raw`` is copied unchanged.  Feed the copy to
``mvp optimum --scores``.  ``--noise 0.88`` brings the `grasp` scores' within-object
reliability (0.89 of their variance is signal, from the repeats' correlation) down to the
physics scores' (0.50)::

    python scripts/noisy_scores.py --scores data/scores --out S/scores --noise 0.88
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402


def add_noise(scores: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
    """(K,) ``scores`` plus N(0, (noise * their standard deviation)^2) per view."""
    scores = np.asarray(scores, dtype=np.float64)
    return scores + rng.normal(0.0, noise * float(scores.std()), size=scores.shape)


def repeat_correlation(raw: np.ndarray) -> float | None:
    """Pearson correlation over an object's views between the first two repeats of ``raw``
    (K, R), or None (one repeat, or a constant one)."""
    raw = np.asarray(raw, dtype=np.float64)
    if raw.ndim != 2 or raw.shape[1] < 2 or raw[:, 0].std() == 0 or raw[:, 1].std() == 0:
        return None
    return float(np.corrcoef(raw[:, 0], raw[:, 1])[0, 1])


def main() -> None:
    from pipeline.rng import item_rng
    from scripts.score_copy import copy_scores, yaw_groups

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--views", type=Path, default=Path("data/views"))
    ap.add_argument("--scores", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--noise", type=float, required=True, help="noise SD / the scores' SD")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rs: list[float | None] = []

    def noisy(oid: str, data: dict, s: dict) -> np.ndarray:
        rs.append(repeat_correlation(s["raw"]))
        rng = item_rng(a.seed, "noisy-scores", oid)
        agg = np.empty_like(s["aggregate"], dtype=np.float64)
        for idx in yaw_groups(data, len(agg)):
            agg[idx] = add_noise(s["aggregate"][idx], a.noise, rng)
        return agg

    try:
        if not a.noise >= 0:
            raise MvpError(f"--noise {a.noise}: give a noise scale >= 0")
        attrs = {"noise": a.noise, "noise_seed": a.seed}
        ids = copy_scores(a.views, a.scores, a.out, attrs, noisy)
    except (MvpError, OSError) as err:
        sys.exit(f"error: {err}")
    print(f"{len(ids)} objects, noise {a.noise} x each object's score SD -> {a.out}")
    r = [x for x in rs if x is not None]
    if r:  # Spearman-Brown: the mean of two repeats holds 2r / (1 + r) of its variance as signal
        m = float(np.median(r))
        rel = 2 * m / (1 + m)
        print(
            f"input: repeats correlate at a median r = {m:.2f} within objects ({len(r)} objects), "
            f"so the aggregate is {rel:.2f} signal; with the noise about {rel / (1 + a.noise**2):.2f}"
        )


if __name__ == "__main__":
    main()
