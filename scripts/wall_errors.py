"""Where a network's test error lies: at the wall poses or elsewhere (docs/admissible_labels.md).

A wall pose is one where Eq. 1 carries the object's canonical optimum out of the admissible
region (``pipeline.dataset.samples.at_wall``): ``samples.label: eq1`` redraws it, and
``eq1_admissible`` / ``eq1_nearest`` label it with another view. Elsewhere every label is Eq. 1's,
so networks trained on different labels can be compared there on the same samples. For each
``--run NAME=CHECKPOINT@STORE``, the checkpoint's translation error (cm, L2 of Δt, as
``metrics/train.json``'s ``trans_err_cm``) on the store's test split, split into those two::

    python scripts/wall_errors.py --params params.yaml [--optima data/optima.json] \\
        --run default=models/mvpnet.pt@data/samples.zarr --run wall=m.pt@wall.zarr

The store's labels are the ones judged, whatever labels the network was trained on. Each row
also counts, at the wall poses and elsewhere, the test samples whose predicted camera position
leaves the admissible region around the object, for any reason and (in brackets) by azimuth or
sight line: where a routed checkpoint deciding with this network on every reason, or on `mvp
route`'s default, would ask its wall network (docs/wall_policy.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.config import load_params  # noqa: E402
from pipeline.dataset.samples import at_wall  # noqa: E402
from pipeline.errors import MvpError  # noqa: E402
from pipeline.inference import WALL_REASONS  # noqa: E402
from pipeline.sim.layout import Layout  # noqa: E402


def wall_mask(params, optima: dict, store: Path) -> np.ndarray:
    """(N,) bool over the store's test split, in its stored order: the wall poses."""
    import zarr

    root = zarr.open_group(str(store), mode="r")
    ids = root.attrs["object_ids"]
    g = root["test"]
    lay = Layout.from_config(params.scene)
    poses = np.asarray(g["obj_pose"][:], dtype=np.float64)
    out = np.zeros(len(poses), dtype=bool)
    for i, (pose, j) in enumerate(zip(poses, g["object_index"][:], strict=True)):
        rec = optima[ids[int(j)]]
        if rec.get("status") in ("ok", "fallback"):
            out[i] = at_wall(rec, pose, params.views, lay)
    return out


def test_errors(checkpoint: Path, store: Path) -> np.ndarray:
    """(N,) translation errors (m) of the checkpoint over the store's test split, stored order."""
    return test_predictions(checkpoint, store)[0]


def test_predictions(checkpoint: Path, store: Path) -> tuple[np.ndarray, np.ndarray]:
    """The checkpoint over the store's test split, stored order: (N,) translation errors (m) and
    (N, 3) predicted camera positions in the world (Eq. 2 inverted from each sample's camera)."""
    import zarr

    from pipeline.dataset.loader import SamplesDataset, make_loader
    from pipeline.geometry import quat_to_matrix
    from pipeline.inference import load_model
    from pipeline.training import predict_split

    lm = load_model(checkpoint, trace=False)
    if lm.wall is not None:
        raise MvpError(
            f"{checkpoint}: a routed checkpoint (mvp route), whose choice needs the admissible "
            "region; pass its primary and wall checkpoints as two --run"
        )
    loader = make_loader(SamplesDataset(store, "test", shuffle=False), 64)
    dt_hat, _, dt, _ = predict_split(lm.net, loader, "cpu")
    cams = np.asarray(zarr.open_group(str(store), mode="r")["test"]["cam_pose"][:], np.float64)
    pos = np.stack([c[:3] + quat_to_matrix(c[3:]) @ d for c, d in zip(cams, dt_hat, strict=True)])
    return np.linalg.norm(dt_hat - dt, axis=-1), pos


def leave_reasons(params, store: Path, pos: np.ndarray) -> list[str | None]:
    """Why each predicted position ``pos`` (world) is not admissible around its test sample's
    object (its true centre; the evaluation tests around the centre it estimates), None where it
    is: the first failing of ``pipeline.evaluation.relook.CLAMP_REASONS``.  A routed checkpoint
    with this network deciding (docs/wall_policy.md) asks its wall network where the reason is
    one of its ``--on`` reasons."""
    import zarr

    from pipeline.evaluation.relook import clamp_reason

    poses = np.asarray(zarr.open_group(str(store), mode="r")["test"]["obj_pose"][:], np.float64)
    lay = Layout.from_config(params.scene)
    return [clamp_reason(p, o[:3], params.views, lay) for p, o in zip(pos, poses, strict=True)]


def paired_difference(
    a: np.ndarray, b: np.ndarray, resamples: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """mean(b - a) over the same samples, with a percentile-bootstrap 95 % interval (samples
    resampled with replacement, the same indices for both, as ``pipeline.metrics`` pairs
    trials)."""
    d = np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64)
    idx = np.random.default_rng(seed).integers(0, len(d), size=(resamples, len(d)))
    lo, hi = np.percentile(d[idx].mean(axis=1), [2.5, 97.5])
    return float(d.mean()), float(lo), float(hi)


def parse_run(text: str) -> tuple[str, Path, Path]:
    name, sep, rest = text.partition("=")
    ck, sep2, store = rest.partition("@")
    if not (sep and sep2 and name and ck and store):
        raise MvpError(f"--run {text!r}: write NAME=CHECKPOINT@STORE")
    return name, Path(ck), Path(store)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--optima", type=Path, default=Path("data/optima.json"))
    ap.add_argument("--run", action="append", required=True, help="NAME=CHECKPOINT@STORE")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows and pairs here")
    ap.add_argument(
        "--paired",
        action="append",
        default=[],
        help="A,B: two run names; on every store both ran on, B's error minus A's, paired over "
        "the same samples, at the wall poses and elsewhere (95 %% bootstrap interval)",
    )
    a = ap.parse_args(argv)
    try:
        params = load_params(a.params)
        if not a.optima.is_file():
            raise MvpError(f"{a.optima}: no optima; run `dvc repro optimum`")
        optima = json.loads(a.optima.read_text())
        runs = [parse_run(r) for r in a.run]
        pairs = [tuple(p.split(",")) for p in a.paired]
        for p in pairs:
            if len(p) != 2 or not all(x in {r[0] for r in runs} for x in p):
                raise MvpError(f"--paired {','.join(p)}: write A,B with two --run names")
        for _, ck, store in runs:  # every input checked before the first run's work
            if not store.exists():
                raise MvpError(f"{store}: no samples store; write one with `mvp samples`")
            if not ck.is_file():
                raise MvpError(f"{ck}: no checkpoint; train one with `mvp train`")
        rows, errs, walls = [], {}, {}
        for name, ck, store in runs:
            err, pos = test_predictions(ck, store)
            err = 100 * err
            why = leave_reasons(params, store, pos)
            leaves = np.array([r is not None for r in why])
            by_wall = np.array([r in WALL_REASONS for r in why])
            if str(store) not in walls:  # a store's poses are the same for every run on it
                walls[str(store)] = wall_mask(params, optima, store)
            wall = walls[str(store)]
            errs[(name, str(store))] = (err, wall)
            row = {"run": name, "samples": str(store), "n": len(err), "all_cm": float(err.mean())}
            for key, m in (("wall", wall), ("elsewhere", ~wall)):  # None: no such pose
                row[f"n_{key}"] = int(m.sum())
                row[f"{key}_cm"] = float(err[m].mean()) if m.any() else None
                row[f"{key}_median_cm"] = float(np.median(err[m])) if m.any() else None
                # the predicted view leaves the region: where a routed primary hands over (on
                # any reason, and on mvp route's default, the wall poses' own two)
                row[f"{key}_leaves"] = int(leaves[m].sum())
                row[f"{key}_leaves_wall_reasons"] = int(by_wall[m].sum())
            rows.append(row)
        paired = []
        for pa, pb in pairs:
            for (name, store), (err_b, wall) in errs.items():
                if name != pb or (pa, store) not in errs:
                    continue
                err_a = errs[(pa, store)][0]
                for key, m in (("wall", wall), ("elsewhere", ~wall)):
                    if m.any():
                        d, lo, hi = paired_difference(err_a[m], err_b[m])
                        paired.append(
                            {"a": pa, "b": pb, "samples": store, "poses": key,
                             "n": int(m.sum()), "diff_cm": d, "low": lo, "high": hi}
                        )  # fmt: skip
    except MvpError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(
        "| run | test samples | all (cm) | wall poses: n, mean (median) | elsewhere: n, mean (median) "
        "| prediction leaves the region (by azimuth or sight line): at the walls, elsewhere |"
    )
    print("|---|---|---|---|---|---|")

    def cell(r: dict, key: str) -> str:
        if r[f"{key}_cm"] is None:
            return "0, —"
        return f"{r[f'n_{key}']}, {r[f'{key}_cm']:.2f} ({r[f'{key}_median_cm']:.2f})"

    for r in rows:
        print(
            f"| {r['run']} | {r['samples']} ({r['n']}) | {r['all_cm']:.2f} | "
            f"{cell(r, 'wall')} | {cell(r, 'elsewhere')} | "
            f"{r['wall_leaves']} ({r['wall_leaves_wall_reasons']}) of {r['n_wall']}, "
            f"{r['elsewhere_leaves']} ({r['elsewhere_leaves_wall_reasons']}) of {r['n_elsewhere']} |"
        )
    for p in paired:
        print(
            f"{p['b']} − {p['a']} on {p['samples']}, {p['poses']} ({p['n']}): "
            f"{p['diff_cm']:+.2f} cm [{p['low']:+.2f}, {p['high']:+.2f}]"
        )
    if a.json is not None:
        a.json.write_text(json.dumps({"rows": rows, "paired": paired}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
