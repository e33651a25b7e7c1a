"""The ``make results`` protocol over several training seeds -> ``reports/seeds.md``.

One trained network is one draw of the training: retraining the default with another
``train.seed`` moves its SR-5 by 2-4 points on the same 1000 trials per group
(docs/label_neighbourhood.md, "The default network reseeded"). ``make results`` trains nothing
and evaluates the one network ``dvc repro`` trained, so its paired intervals cover the trials,
not the training. This script (``make results-seeds``, after ``make results``) retrains the same
network on the same samples with each of ``--seeds`` (``train.seed``, nothing else changed) and
runs each on the very same trials (``mvp results --methods initial,optimized``, no
Contact-GraspNet pass) through ``scripts/ablations.py``'s results protocol: the full model,
tagged ``seed<N>`` (``models/ablations/seed<N>/full/``, ``metrics/ablations/seed<N>/full.json``;
an interrupted run resumes, a finished seed is not rerun). The report then takes the seed mean
over the reference run (``metrics/results.json``: the ``dvc repro`` network) and the new ones:

* MVPNet − initial, the difference of the seed means (``seed_compare.seed_mean_diff``);
* the share of the label's and the oracle's gain over initial it realises
  (``seed_compare.seed_mean_share``), those two read from the reference run (neither runs a
  network, so they are the same for every seed);

each with the two-level bootstrap (trials, then the runs with replacement), so the spread
between retrained networks is in the interval::

    python scripts/seed_results.py --seeds 1 2 [--reference metrics/results.json] \\
        [--params params.yaml] [--set KEY=VALUE ...] [--dry-run]

It costs one training and one ``initial,optimized`` evaluation per seed: 514-578 s each at the
default's 400 trials per group on 2 cores of an AVX-512 EPYC (about 5 min 20 s + 3 min 50 s;
session 45, docs/results.md "Training seeds").
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from dataclasses import asdict
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402
from pipeline.io import atomic_file  # noqa: E402


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


abl = _script("ablations")
seed_compare = _script("seed_compare")

SHARES = ("label", "oracle")


def _cell(d) -> str:
    return f"{d.diff:+.1f} [{d.low:+.1f}, {d.high:+.1f}]"


def _share_cell(d) -> str:
    return (
        "— (the reference gains nothing)"
        if d is None
        else f"{d.diff:.0f} [{d.low:.0f}, {d.high:.0f}]"
    )


def seed_report(
    reference: dict,
    runs: dict[str, dict],
    train: dict[str, dict | None],
    boot: int = 4000,
) -> tuple[str, dict]:
    """Markdown and a JSON summary of the reference run and each seed's run, per detector and
    group: each run's MVPNet − initial, the seed-mean gain and its shares of the label's and
    the oracle's gain. ``runs``: seed name -> its ``mvp results`` metrics (the same trials as
    the reference, else MvpError); ``train``: seed name -> its train metrics."""
    names = ["reference", *runs]
    all_runs = [reference, *runs.values()]
    lines = [
        "# MVPNet over training seeds (the `make results` protocol)",
        "",
        f"The reference network (`dvc repro`, `metrics/results.json`) and {len(runs)} more, each",
        "retrained on the same samples with another `train.seed` and run on the very same trials",
        "(`scripts/seed_results.py`). SR-5 points; intervals are 95 % two-level bootstraps over",
        "the trials and the runs, so the training's spread is in them. The label's and the",
        "oracle's rows are the reference run's (they run no network).",
        "",
        "| Run | test translation error (cm) |",
        "|---|---|",
    ]
    for name in names:
        t = train.get(name) or {}
        err = (t.get("test") or {}).get("trans_err_cm")
        lines.append(f"| {name} | {'–' if err is None else f'{err:.2f}'} |")
    summary: dict = {"runs": names, "detectors": {}}
    for det, groups in reference.get("per_trial", {}).items():
        if any(det not in r.get("per_trial", {}) for r in all_runs[1:]):
            continue
        lines += [
            "",
            f"## {det}",
            "",
            "| Group | each run's MVPNet − initial | seed mean − initial [CI] | "
            + " | ".join(f"share of {s}'s gain % [CI]" for s in SHARES)
            + " | trials |",
            "|---|---|---|" + "---|" * len(SHARES) + "---|",
        ]
        for group in groups:
            if any(group not in r["per_trial"][det] for r in all_runs[1:]):
                continue
            d, sa, sb, n = seed_compare.seed_mean_diff(
                [reference], all_runs, det, group, "initial", "optimized", boot=boot
            )
            gains = sb - sa[0]  # each run's optimized − the initial view (the same in every run)
            row = {"gain": asdict(d), "each": [round(float(g), 3) for g in gains], "trials": n}
            cells = []
            for ref in SHARES:
                if ref not in reference["per_trial"][det][group]["c5"]:
                    cells.append(f"— (no {ref} rows)")
                    continue
                sh, _g, _n = seed_compare.seed_mean_share(
                    reference, all_runs, det, group, ref, "optimized", boot=boot
                )
                row[f"share_{ref}"] = None if sh is None else asdict(sh)
                cells.append(_share_cell(sh))
            each = " / ".join(f"{g:+.1f}" for g in gains)
            lines.append(f"| {group} | {each} | {_cell(d)} | " + " | ".join(cells) + f" | {n} |")
            summary["detectors"].setdefault(det, {})[group] = row
    if not summary["detectors"]:
        raise MvpError("no detector and group in every run's per_trial counts")
    return "\n".join(lines) + "\n", summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--seeds", type=int, nargs="+", required=True, help="train.seed of each extra network"
    )
    ap.add_argument("--reference", type=Path, default=Path("metrics/results.json"))
    ap.add_argument("--reference-train", type=Path, default=Path("metrics/train.json"))
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--samples", type=Path, default=Path("data/samples.zarr"))
    ap.add_argument("--optima", type=Path, default=Path("data/optima.json"))
    ap.add_argument(
        "--set", dest="extra", action="append", default=[], metavar="KEY=VALUE",
        help="extra param for every seed's network (repeatable)",
    )  # fmt: skip
    ap.add_argument("--report", type=Path, default=Path("reports/seeds.md"))
    ap.add_argument("--summary", type=Path, default=Path("metrics/seeds.json"))
    ap.add_argument("--bootstrap", type=int, default=4000)
    ap.add_argument("--dry-run", action="store_true")
    a = ap.parse_args(argv)
    if not a.reference.is_file():
        raise MvpError(
            f"--reference {a.reference}: no such file; run `make results` first (its network is"
            " the reference every seed is paired with)"
        )
    reference = json.loads(a.reference.read_text())
    if not reference.get("per_trial"):
        raise MvpError(f"--reference {a.reference}: no per-trial counts; rerun `mvp results`")
    base = yaml.safe_load(a.params.read_text()) or {}
    own = (base.get("train") or {}).get("seed")
    own = base.get("seed", 0) if own is None else own
    if len(set(a.seeds)) != len(a.seeds) or own in a.seeds:
        raise MvpError(
            f"--seeds {a.seeds}: give distinct seeds other than {own}, the reference network's"
            f" train.seed in {a.params}"
        )
    if any(kv.partition("=")[0].removeprefix("++") == "train.seed" for kv in a.extra):
        raise MvpError("--set train.seed=...: give the seeds with --seeds")
    runs: dict[str, dict] = {}
    train: dict[str, dict | None] = {}
    if a.reference_train.is_file():
        train["reference"] = json.loads(a.reference_train.read_text())
    for seed in a.seeds:
        results, notes, tr = abl.run_results(
            [f"train.seed={seed}", *a.extra], a.dry_run, ["full"], a.params,
            samples=a.samples, optima=a.optima, tag=f"seed{seed}",
        )  # fmt: skip
        if a.dry_run:
            continue
        if results.get("full") is None:
            raise MvpError(f"seed {seed}: {notes.get('full', 'no metrics')}")
        runs[f"seed {seed}"], train[f"seed {seed}"] = results["full"], tr.get("full")
    if a.dry_run:
        return 0
    md, summary = seed_report(reference, runs, train, a.bootstrap)
    for path, text in ((a.report, md), (a.summary, json.dumps(summary, indent=1) + "\n")):
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(path) as tmp:
            tmp.write_text(text)
    print(md)
    print(f"seed_results: {len(runs) + 1} runs -> {a.report}, {a.summary}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except MvpError as err:
        sys.exit(f"seed_results: {err}")
