"""Unseen-object errors of training recipes, paired on the same held-out samples.

Each run is a ``mvp train`` with ``train.holdout_objects`` (docs/holdout.md): its
``train.json`` names the objects it never trained on. Runs that held out the same objects are
scored on the same samples of them: every sample of those objects (both splits) whose index
(``sample_seed``) is in every run's store, so a 6000-sample store and an 11 000-sample one (the
same first 6000 scenes) or stores of other input sizes compare sample for sample. Per run: the
mean translation error on those samples, per object and over all, from the run's checkpoint
as decisions run it (BatchNorm folded). Against the first run: the paired difference with a
95 % interval from a two-level bootstrap, objects with replacement and then samples within each
(the objects are the unit that varies; a handful of them is a wide interval)::

    python scripts/holdout_errors.py A=runA B=runB --json out.json [--curves fig.png]

A run is a folder with ``params.yaml``-made ``train.json``, ``mvpnet.pt``, ``live/`` and the
store it trained on, or ``NAME=DIR:STORE`` to name the store. ``--curves`` draws each run's
per-epoch error on the same objects' test split and on the held-out objects (DVCLive's
``test/`` and ``holdout/trans_err_cm.tsv``); with ``--curves-only``, from those files and
``train.json`` alone (the committed runs in ``metrics/holdout/`` keep no checkpoint or store).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from committed_figure import save_png  # noqa: E402

from pipeline.errors import MvpError  # noqa: E402


@dataclass(frozen=True)
class Run:
    name: str
    folder: Path
    store: Path
    metrics: dict


def parse_run(spec: str) -> Run:
    """``NAME=DIR`` (the store: DIR/samples.zarr) or ``NAME=DIR:STORE``."""
    name, sep, rest = spec.partition("=")
    if not sep or not name or not rest:
        raise MvpError(f"run {spec!r}: write NAME=DIR or NAME=DIR:STORE")
    folder, _, store = rest.partition(":")
    folder = Path(folder)
    metrics_path = folder / "train.json"
    try:
        metrics = json.loads(metrics_path.read_text())
    except (OSError, ValueError) as err:
        raise MvpError(f"{metrics_path}: not a readable mvp train metrics file ({err})") from None
    if not metrics.get("holdout_objects"):
        raise MvpError(
            f"{metrics_path}: trained on every object; retrain with train.holdout_objects > 0"
        )
    return Run(name, folder, Path(store) if store else folder / "samples.zarr", metrics)


def held_indices(run: Run) -> tuple[list[str], list[int]]:
    """(the store's object ids, the ``object_index`` of each object the run held out)."""
    from pipeline.dataset.loader import open_store

    root, _ = open_store(run.store)
    ids = [str(i) for i in root.attrs.get("object_ids", [])]
    try:
        return ids, [ids.index(name) for name in run.metrics["holdout_objects"]]
    except ValueError:
        raise MvpError(
            f"{run.store}: lacks an object {run.name} held out; use its own store"
        ) from None


def sample_errors(run: Run, batch_size: int = 64) -> dict[int, tuple[str, float]]:
    """{sample index: (object id, translation error in cm)} over both splits' samples of the
    run's held-out objects."""
    import torch

    from pipeline.dataset.loader import SamplesDataset, make_loader, open_store, read_arrays
    from pipeline.inference import load_model
    from pipeline.training import predict_split

    _, info = open_store(run.store)
    ids, held = held_indices(run)
    model = load_model(run.folder / "mvpnet.pt", trace=False)
    if (info.n_points, info.mask_size) != (model.n_points, model.mask_size):
        raise MvpError(
            f"{run.folder}/mvpnet.pt: made for {model.n_points} points and a {model.mask_size}² "
            f"mask, but {run.store} holds {info.n_points} and {info.mask_size}²; name its store"
        )
    out: dict[int, tuple[str, float]] = {}
    for split in ("train", "test"):
        ds = SamplesDataset(run.store, split, shuffle=False, only_objects=held)
        with torch.no_grad():
            dt_hat, _, dt, _ = predict_split(model.net, make_loader(ds, batch_size), "cpu")
        a = read_arrays(run.store, split, ("sample_seed", "object_index"))
        err = 100 * np.linalg.norm(dt_hat - dt, axis=1)
        for s, o, e in zip(a["sample_seed"][ds.rows], a["object_index"][ds.rows], err, strict=True):
            out[int(s)] = (ids[int(o)], float(e))
    return out


def rule_errors(run: Run) -> dict[int, float]:
    """{sample index: translation error (cm)} of the world-frame centroid rule (the training
    reference ``centroid_offset``, its mean offset taken over the objects the run trained on) on
    the run's held-out samples."""
    from pipeline.dataset.loader import SamplesDataset, read_arrays
    from pipeline.training import reference_predictions

    _, held = held_indices(run)
    trained = SamplesDataset(run.store, "train", shuffle=False, drop_objects=held).rows
    out: dict[int, float] = {}
    for split in ("train", "test"):
        rows = SamplesDataset(run.store, split, shuffle=False, only_objects=held).rows
        dt_hat, _ = reference_predictions(run.store, trained, (split, rows))["centroid_offset"]
        a = read_arrays(run.store, split, ("sample_seed", "delta_t"))
        err = 100 * np.linalg.norm(dt_hat - a["delta_t"][rows], axis=1)
        out |= {int(k): float(e) for k, e in zip(a["sample_seed"][rows], err, strict=True)}
    return out


def paired_difference(
    obj: np.ndarray, diff: np.ndarray, b: int = 4000, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of ``diff`` (per sample) with a 95 % interval: objects resampled with replacement,
    then each drawn object's samples with replacement."""
    rng = np.random.default_rng(seed)
    groups = [diff[obj == o] for o in np.unique(obj)]
    means = np.empty(b)
    for i in range(b):
        picked = rng.integers(len(groups), size=len(groups))
        draws = [groups[j][rng.integers(len(groups[j]), size=len(groups[j]))] for j in picked]
        means[i] = np.concatenate(draws).mean()
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(diff.mean()), float(lo), float(hi)


def fold_arrays(runs: list[Run]) -> tuple[list[str], np.ndarray, dict[str, np.ndarray]]:
    """(held-out objects, the object of each common sample (S,), {run: errors (S,) cm, and
    "centroid rule": the rule's on the first run's store}) for runs that held out the same
    objects."""
    held = {tuple(r.metrics["holdout_objects"]) for r in runs}
    if len(held) != 1:
        raise MvpError(
            "the runs held out different objects ("
            + "; ".join(f"{r.name}: {r.metrics['holdout_objects']}" for r in runs)
            + "); train them with the same seed and train.holdout_objects"
        )
    errs = {r.name: sample_errors(r) for r in runs}
    common = sorted(set.intersection(*(set(e) for e in errs.values())))
    if not common:
        raise MvpError("the runs' stores share no sample of the held-out objects")
    obj = np.array([errs[runs[0].name][s][0] for s in common])
    table = {
        name: np.array([e[s][1] for s in common], dtype=np.float64) for name, e in errs.items()
    }
    rule = rule_errors(runs[0])
    table[RULE] = np.array([rule[s] for s in common])
    return list(held.pop()), obj, table


#: the no-network row: the world-frame centroid rule (``centroid_offset``)
RULE = "centroid rule"


def summary(
    runs: list[Run], names: list[str], obj: np.ndarray, table: dict[str, np.ndarray], b: int
) -> dict:
    """Each run's mean and per-object error, and each run (and the rule) − the first run."""
    first = table[runs[0].name]
    result: dict = {"samples": len(obj), "objects": names, "runs": {}}
    for r in runs:
        e = table[r.name]
        row = {
            "trans_err_cm": float(e.mean()),
            "per_object_cm": {o: float(e[obj == o].mean()) for o in names},
            "same_objects_test_cm": r.metrics["test"]["trans_err_cm"],
            "epochs": r.metrics["epochs"],
            "n_train": r.metrics["n_train"],
        }
        if r is not runs[0]:
            row["minus_first_cm"] = paired_difference(obj, e - first, b)
        result["runs"][r.name] = row
    e = table[RULE]
    result["centroid_rule"] = {
        "trans_err_cm": float(e.mean()),
        "per_object_cm": {o: float(e[obj == o].mean()) for o in names},
        "minus_first_cm": paired_difference(obj, e - first, b),
    }
    return result


def compare(runs: list[Run], b: int = 4000) -> dict:
    """Per-run errors on the common held-out samples, and each run − the first, for runs that
    held out the same objects."""
    names, obj, table = fold_arrays(runs)
    return summary(runs, names, obj, table, b)


def compare_folds(runs: list[Run], b: int = 4000) -> dict:
    """Runs grouped into folds by the objects they held out (a fold: the same recipes, in the
    same order, trained with another seed); each fold's :func:`compare`, and with several
    folds the pooled comparison (every fold's samples, (fold, object) the bootstrap's unit)."""
    folds: dict[tuple[str, ...], list[Run]] = {}
    for r in runs:
        folds.setdefault(tuple(r.metrics["holdout_objects"]), []).append(r)
    groups = list(folds.values())
    if len(groups) == 1:
        return compare(groups[0], b)
    order = [r.name for r in groups[0]]
    for g in groups[1:]:
        if [r.name for r in g] != order:
            raise MvpError(
                f"folds hold other runs ({[r.name for r in g]} against {order}); give every "
                "fold the same recipes, by name, in the same order"
            )
    out: dict = {"folds": []}
    pooled_obj, pooled = [], {name: [] for name in [*order, RULE]}
    for k, g in enumerate(groups):
        names, obj, table = fold_arrays(g)
        out["folds"].append(summary(g, names, obj, table, b))
        pooled_obj.append(np.array([f"{k}:{o}" for o in obj]))
        for name in pooled:
            pooled[name].append(table[name])
    obj = np.concatenate(pooled_obj)
    table = {name: np.concatenate(v) for name, v in pooled.items()}
    out["pooled"] = summary(groups[0], sorted(set(obj)), obj, table, b)
    return out


def fold_markdown(result: dict, first: str) -> str:
    lines = [
        f"Held-out objects ({len(result['objects'])}): {', '.join(result['objects'])}; "
        f"{result['samples']} samples of them in every store.",
        "",
        f"| run | epochs | training samples | same-object test (cm) | held-out (cm) "
        f"| − {first} (cm, 95 %) |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in result["runs"].items():
        d = r.get("minus_first_cm")
        diff = "—" if d is None else f"{d[0]:+.2f} [{d[1]:+.2f}, {d[2]:+.2f}]"
        lines.append(
            f"| {name} | {r['epochs']} | {r['n_train']} | {r['same_objects_test_cm']:.2f} "
            f"| {r['trans_err_cm']:.2f} | {diff} |"
        )
    c = result["centroid_rule"]
    d = c["minus_first_cm"]
    lines.append(
        f"| world centroid rule (no network; {first}'s objects) | — | — | — "
        f"| {c['trans_err_cm']:.2f} | {d[0]:+.2f} [{d[1]:+.2f}, {d[2]:+.2f}] |"
    )
    lines += ["", "Per held-out object (cm):", ""]
    cols = list(result["runs"]) + ["centroid rule"]
    lines += ["| object | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for o in result["objects"]:
        vals = [r["per_object_cm"][o] for r in result["runs"].values()] + [c["per_object_cm"][o]]
        lines.append(f"| {o} | " + " | ".join(f"{v:.1f}" for v in vals) + " |")
    return "\n".join(lines)


def markdown(result: dict, first: str) -> str:
    """One fold's tables, or each fold's and then the pooled one."""
    if "folds" not in result:
        return fold_markdown(result, first)
    parts = [f"### Fold {k}\n\n" + fold_markdown(f, first) for k, f in enumerate(result["folds"])]
    p = result["pooled"]
    lines = [
        f"### Pooled: {len(result['folds'])} folds, {len(p['objects'])} (fold, object) pairs, "
        f"{p['samples']} samples",
        "",
        f"| run | held-out (cm) | − {first} (cm, 95 %) |",
        "|---|---|---|",
    ]
    for name, r in [*p["runs"].items(), ("world centroid rule (no network)", p["centroid_rule"])]:
        d = r.get("minus_first_cm")
        diff = "—" if d is None else f"{d[0]:+.2f} [{d[1]:+.2f}, {d[2]:+.2f}]"
        lines.append(f"| {name} | {r['trans_err_cm']:.2f} | {diff} |")
    return "\n\n".join(parts + ["\n".join(lines)])


def read_curve(path: Path) -> list[float]:
    rows = path.read_text().splitlines()[1:]
    return [float(r.split("\t")[1]) for r in rows]


def plot_curves(runs: list[Run], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for k, r in enumerate(runs):
        base = r.folder / "live" / "plots" / "metrics"
        colour = f"C{k}"
        for split, style in (("test", "-"), ("holdout", "--")):
            ys = read_curve(base / split / "trans_err_cm.tsv")
            label = f"{r.name}: {'same objects (test)' if split == 'test' else 'held-out objects'}"
            ax.plot(range(1, len(ys) + 1), ys, style, color=colour, marker="o", label=label)
    ref = runs[0].metrics["reference_holdout"]["centroid_offset"]["trans_err_cm"]
    ax.axhline(ref, color="grey", lw=1, ls=":", label="world centroid rule, held-out")
    ax.set_xlabel("epoch")
    ax.set_ylabel("translation error (cm)")
    ax.set_title("MVPNet's error per epoch: the objects it trains on vs objects it never saw")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_png(fig, out)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="NAME=DIR or NAME=DIR:STORE (first: the reference)")
    ap.add_argument("--json", type=Path, default=None, help="also write the result here")
    ap.add_argument("--curves", type=Path, default=None, help="draw the per-epoch curves (PNG)")
    ap.add_argument("--b", type=int, default=4000, help="bootstrap resamples")
    ap.add_argument(
        "--curves-only",
        action="store_true",
        help="only draw --curves (from each run's train.json and live/; no checkpoint or store)",
    )
    args = ap.parse_args(argv)
    runs = [parse_run(s) for s in args.runs]
    if args.curves_only:
        if args.curves is None:
            raise MvpError("--curves-only: name the figure with --curves FILE.png")
        plot_curves(runs, args.curves)
        print(f"-> {args.curves}")
        return
    result = compare_folds(runs, args.b)
    print(markdown(result, runs[0].name))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    if args.curves is not None:
        plot_curves(runs, args.curves)
        print(f"-> {args.curves}")


if __name__ == "__main__":
    try:
        main()
    except MvpError as err:
        sys.exit(f"holdout_errors: {err}")
