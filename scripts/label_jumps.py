"""How far each admissible label moves from Eq. 1's clamped optimum (docs/admissible_labels.md).

Over the training poses of a samples store, at every pose where Eq. 1's optimum is inadmissible,
the distance (world, cm) from the clamped optimum (what ``eq1`` and the ``label`` relook use) to
the Eq. 1 position of ``samples.label: eq1_admissible``'s pick (the best-scoring admissible ranked
view) and of ``eq1_nearest``'s (the admissible ranked view nearest the optimum)::

    python scripts/label_jumps.py --params params.yaml --samples data/samples.zarr \\
        [--optima data/optima.json]

A store of ``eq1`` labels holds only the poses where the optimum was admissible (the rest were
redrawn), so use one written with an admissible label, whose draws are never rejected.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.config import load_params  # noqa: E402
from pipeline.dataset.samples import admissible_optimum  # noqa: E402
from pipeline.errors import MvpError  # noqa: E402
from pipeline.evaluation.relook import clamp_to_region  # noqa: E402
from pipeline.geometry import best_position  # noqa: E402
from pipeline.sim.layout import Layout  # noqa: E402
from pipeline.views import admissible  # noqa: E402

PICKS = ("best", "nearest")


def jumps(params, optima: dict, object_ids: list[str], poses, objects) -> np.ndarray:
    """(n, 2) distances (m) of the two picks from the clamped optimum, one row per pose whose
    Eq. 1 optimum is inadmissible (NaN where a pick has no admissible view)."""
    lay = Layout.from_config(params.scene)
    rng = np.random.default_rng(0)  # only the clamp's fallback (a grid with no clear view) draws
    rows = []
    for pose, j in zip(poses, objects, strict=True):
        rec = optima[object_ids[int(j)]]
        if rec.get("status") not in ("ok", "fallback"):
            continue
        t0 = best_position(pose[:3], pose[3:], np.asarray(rec["position"], dtype=np.float64))
        if admissible(t0[None], pose[:3], params.views, lay)[0]:
            continue
        clamped, _ = clamp_to_region(t0, pose[:3], params.views, lay, rng)
        row = []
        for pick in PICKS:
            p = admissible_optimum(rec, pose, params.views, lay, pick)
            t = None if p is None else best_position(pose[:3], pose[3:], p)
            row.append(np.nan if t is None else float(np.linalg.norm(t - clamped)))
        rows.append(row)
    return np.asarray(rows, dtype=np.float64).reshape(-1, len(PICKS))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--samples", type=Path, required=True, help="a samples store (zarr)")
    ap.add_argument("--optima", type=Path, default=Path("data/optima.json"))
    a = ap.parse_args(argv)
    import zarr

    try:
        params = load_params(a.params)
        if not a.samples.exists():
            raise MvpError(f"{a.samples}: no samples store; write one with `mvp samples`")
        root = zarr.open_group(str(a.samples), mode="r")
        g = root["train"]
        poses = np.asarray(g["obj_pose"][:], dtype=np.float64)
        d = jumps(
            params, json.loads(a.optima.read_text()), root.attrs["object_ids"], poses,
            g["object_index"][:],
        )  # fmt: skip
    except MvpError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{len(d)} of {len(poses)} training poses put Eq. 1's optimum outside the region")
    if not len(d):
        return 0
    for k, pick in enumerate(PICKS):
        x = 100 * d[~np.isnan(d[:, k]), k]
        print(
            f"{pick:8s} from the clamped optimum: median {np.median(x):.1f} cm, "
            f"mean {x.mean():.1f}, p90 {np.percentile(x, 90):.1f} ({len(x)} poses)"
        )
    same = np.isclose(d[:, 0], d[:, 1]) & ~np.isnan(d).any(axis=1)
    print(f"the two picks agree at {100 * same.mean():.0f} % of them")
    return 0


if __name__ == "__main__":
    sys.exit(main())
