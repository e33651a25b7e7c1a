"""The paper's ablations (§IV-D, Tables II-VII) as DVC experiments -> ``reports/ablations.md``.

Each variant changes only ``model.*`` keys, so DVC reruns ``train`` and ``evaluate`` and takes
render .. samples from the cache.  Three axes, one table each (the paper's Economic Grasp /
GraspNet pairs become one table per axis for our detector, ``--detector``, antipodal by default):

* input modalities (Tables II-III): points + mask, w/o point cloud, w/o mask
* point cloud encoders (Tables IV-V): PointNeXt + PointNet++, and each of them paired with DP3's
  LayerNorm MLP encoder (the paper's "+ LayerNorm" rows; Point Transformer is not implemented)
* network architecture (Tables VI-VII): w/o PointNet++, w/o PointNeXt, w/o Transformer (MLP fusion)

The full model is one variant shared by all three tables.  Cells are SR-1 / SR-5 (percent) of the
``optimized`` view (MVPNet's relook); the initial view's rates are given below each table.

Protocols (``--protocol``):

* ``results`` (``make ablations``): the ``make results`` protocol at power.  Each variant is
  trained (``mvp train``, the workspace's samples) into ``models/ablations/<variant>/`` and run with
  ``mvp results --methods initial,optimized`` (``results.trials`` paired trials per group, every
  ``evaluate.detectors``, no Contact-GraspNet pass), metrics in ``metrics/ablations/<variant>.json``.
  Every variant sees the very same trials (same params and seed), so each row carries its paired
  ΔSR-5 against the full model and against the initial view (``pipeline.metrics.paired_runs``) ->
  ``reports/ablations_results.md``.  A variant whose params file, checkpoint and metrics are
  already there is not rerun (an interrupted run resumes); ``--full-checkpoint`` uses a model
  already trained with the full settings (``make ablations``: the ``dvc repro train`` one), and
  ``--full-metrics`` that model's ``mvp results`` run on the same params (``make results``'
  ``metrics/results.json``: its Contact-GraspNet pass is left out of the tables), so the full
  model is not run again.  ``--tag NAME`` keeps one set of variants apart from another (e.g.
  one per default): ``models/ablations/NAME/``, ``metrics/ablations/NAME/``,
  ``reports/ablations_results_NAME.*``.
* ``evaluate`` (the earlier protocol): one DVC experiment per variant, the ``evaluate`` stage's
  80 + 80 trials, modes below.

Modes of ``--protocol evaluate``:

* default: ``dvc exp run -S ...`` per variant, one after another, in the workspace (robust; the
  full model runs last, so the workspace ends on the baseline), each variant's
  ``metrics/evaluate.json`` collected as soon as it finishes;
* ``--queue [--jobs N]``: ``dvc exp run --queue`` for all, ``dvc queue start``, wait, and collect
  from ``dvc exp show --json`` (each queued experiment runs in its own temporary copy);
* ``--report-only``: rewrite the report from ``reports/ablations.json``;
* ``--dry-run``: print the commands.

Run from the repo root: ``python scripts/ablations.py [--protocol results]`` (``make ablations``).  Extra params for every
variant with ``--set train.epochs=4`` (repeatable).
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from pipeline.errors import MvpError
from pipeline.io import atomic_file
from pipeline.metrics import PairedDiff, paired_runs
from pipeline.model.registry import DEFAULT_POINT_ENCODERS, POINT_ENCODER_SETS

BASE = {
    "model.modalities": "points_mask",
    "model.point_encoders": DEFAULT_POINT_ENCODERS,
    "model.fusion": "transformer",
}


def _encoder_rows(axis: str) -> list[tuple[str, str, dict[str, str]]]:
    """The rows of one table that are point-encoder sets, from their one registry."""
    return [
        (s.ablation.variant, s.ablation.label, {"model.point_encoders": name})
        for name, s in POINT_ENCODER_SETS.items()
        if s.ablation is not None and s.ablation.axis == axis
    ]


# axis -> (table title, [(variant id, row label, overrides of BASE)]); the full model is "full"
AXES: dict[str, tuple[str, list[tuple[str, str, dict[str, str]]]]] = {
    "modalities": (
        "Ablation on input modalities (paper Tables II-III)",
        [
            ("full", "Point Cloud + Mask (Ours)", {}),
            ("mask_only", "w/o Point Cloud", {"model.modalities": "mask"}),
            ("points_only", "w/o Mask", {"model.modalities": "points"}),
        ],
    ),
    "point_encoders": (
        "Ablation on point cloud encoders (paper Tables IV-V)",
        [("full", "PointNeXt + PointNet++ (Ours)", {}), *_encoder_rows("point_encoders")],
    ),
    "architecture": (
        "Ablation on network architecture (paper Tables VI-VII)",
        [
            ("full", "MVPNet (Ours)", {}),
            *_encoder_rows("architecture"),
            ("no_transformer", "w/o Transformer", {"model.fusion": "mlp"}),
        ],
    ),
}
GROUPS = ("similar", "novel")
COLUMNS = [(g, k) for g in GROUPS for k in ("sr1", "sr5")]
METRICS_FILE = "metrics/evaluate.json"


def variants(only: list[str] | None = None) -> dict[str, dict[str, str]]:
    """Unique variant id -> full ``model.*`` settings; the full model last.

    ``only``: keep these ids (unknown ids raise SystemExit naming the valid ones).
    """
    out: dict[str, dict[str, str]] = {}
    for _, rows in AXES.values():
        for vid, _, over in rows:
            out.setdefault(vid, {**BASE, **over})
    full = out.pop("full")
    out["full"] = full
    if only:
        unknown = sorted(set(only) - set(out))
        if unknown:
            raise SystemExit(f"ablations: unknown variant(s) {unknown}; choose from {list(out)}")
        out = {k: v for k, v in out.items() if k in only}
    return out


def _cell(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) else None


def rates(metrics: dict | None, detector: str, method: str) -> dict[tuple[str, str], float | None]:
    """{(group, "sr1"|"sr5"): percent or None} from one ``metrics/evaluate.json`` dict."""
    out: dict[tuple[str, str], float | None] = {}
    for g, k in COLUMNS:
        try:
            out[(g, k)] = _cell(metrics[detector][g][method][k])  # type: ignore[index]
        except (KeyError, TypeError):
            out[(g, k)] = None
    return out


def _fmt(x: float | None, best: bool) -> str:
    if x is None:
        return "–"
    s = f"{x:.1f}"
    return f"**{s}**" if best else s


def _missing(rows, results: dict[str, dict | None], notes: dict[str, str]) -> list[str]:
    """The report lines naming a table's variants without metrics (and why), or none."""
    missing = [
        f"`{vid}`: {notes.get(vid, 'no metrics')}" for vid, _, _ in rows if results.get(vid) is None
    ]
    return ["", "Missing: " + "; ".join(missing) + "."] if missing else []


def ablation_tables(
    results: dict[str, dict | None],
    detector: str = "antipodal",
    method: str = "optimized",
    notes: dict[str, str] | None = None,
) -> str:
    """Markdown: one table per ablation axis, a row per variant, SR-1/SR-5 per object group.

    ``results``: variant id -> its ``metrics/evaluate.json`` (None or missing: the run failed;
    its cells read "–").  The best value of each column is bold (ties: all of them).
    ``notes``: variant id -> a reason shown under the table (e.g. the failure message).
    """
    notes = notes or {}
    lines = [
        "# Ablations (paper §IV-D)",
        "",
        f"SR-1 / SR-5 in percent of the `{method}` view, detector `{detector}`; generated by "
        "`scripts/ablations.py` from each experiment's `metrics/evaluate.json`.",
    ]
    for title, rows in AXES.values():
        table = {vid: rates(results.get(vid), detector, method) for vid, _, _ in rows}
        best = {
            col: max((v[col] for v in table.values() if v[col] is not None), default=None)
            for col in COLUMNS
        }
        lines += [
            "",
            f"## {title}",
            "",
            "| Variant | Similar SR-1 | Similar SR-5 | Novel SR-1 | Novel SR-5 |",
            "|---|---|---|---|---|",
        ]
        for vid, label, _ in rows:
            cells = [
                _fmt(table[vid][c], table[vid][c] is not None and table[vid][c] == best[c])
                for c in COLUMNS
            ]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        init = rates(results.get("full"), detector, "initial")
        if any(v is not None for v in init.values()):
            lines += [
                "",
                "Initial view, no relook (full model's trials): "
                + ", ".join(
                    f"{g} SR-1 {_fmt(init[(g, 'sr1')], False)} / SR-5 "
                    f"{_fmt(init[(g, 'sr5')], False)}"
                    for g in GROUPS
                )
                + ".",
            ]
        lines += _missing(rows, results, notes)
    return "\n".join(lines) + "\n"


# --- running -------------------------------------------------------------------------------


def set_args(settings: dict[str, str], extra: list[str]) -> list[str]:
    """``-S`` overrides.  The model keys go as ``++key=value`` (Hydra: add or override), since
    params.yaml may leave them at their defaults and a plain ``key=value`` override of a key
    the file lacks is refused ("Key 'modalities' is not in struct")."""
    args: list[str] = []
    for k, v in settings.items():
        args += ["-S", f"++{k}={v}"]
    for kv in extra:
        args += ["-S", kv]
    return args


def _run(cmd: list[str], dry: bool) -> subprocess.CompletedProcess | None:
    print("+ " + shlex.join(cmd), flush=True)
    if dry:
        return None
    return subprocess.run(cmd, text=True)


def run_sequential(
    extra: list[str], dry: bool, only: list[str] | None = None
) -> tuple[dict[str, dict | None], dict[str, str]]:
    results: dict[str, dict | None] = {}
    notes: dict[str, str] = {}
    for vid, settings in variants(only).items():
        t0 = time.perf_counter()
        res = _run(
            [
                "dvc",
                "exp",
                "run",
                "--name",
                f"abl-{vid}-{int(time.time())}",
                *set_args(settings, extra),
            ],
            dry,
        )
        if res is None:
            continue
        if res.returncode != 0:
            results[vid], notes[vid] = None, f"dvc exp run exited {res.returncode}"
            continue
        results[vid] = json.loads(Path(METRICS_FILE).read_text())
        print(f"ablation {vid}: {time.perf_counter() - t0:.0f} s", flush=True)
    return results, notes


def _find_named(node: Any, names: set[str], found: dict[str, dict]) -> None:
    """Walk ``dvc exp show --json`` output; collect {exp name: its "data" dict}."""
    if isinstance(node, dict):
        if node.get("name") in names and isinstance(node.get("data"), dict):
            found[node["name"]] = node["data"]
        for v in node.values():
            _find_named(v, names, found)
    elif isinstance(node, list):
        for v in node:
            _find_named(v, names, found)


def metrics_of(data: dict) -> dict | None:
    """The evaluate metrics dict inside one experiment's ``data`` from ``dvc exp show --json``."""
    entry = (data.get("metrics") or {}).get(METRICS_FILE) or {}
    return entry.get("data")


def run_queue(
    extra: list[str], jobs: int, dry: bool, only: list[str] | None = None
) -> tuple[dict[str, dict | None], dict[str, str]]:
    tag = int(time.time())
    names = {vid: f"abl-{vid}-{tag}" for vid in variants(only)}
    for vid, settings in variants(only).items():
        res = _run(
            ["dvc", "exp", "run", "--queue", "--name", names[vid], *set_args(settings, extra)], dry
        )
        if res is not None and res.returncode != 0:
            sys.exit(f"ablations: queueing {vid} failed (exit {res.returncode})")
    _run(["dvc", "queue", "start", "--jobs", str(jobs)], dry)
    if dry:
        return {}, {}
    while True:  # `dvc queue status` lists Queued / Running / Success / Failed tasks
        out = subprocess.run(["dvc", "queue", "status"], capture_output=True, text=True).stdout
        if not any(w in out for w in ("Queued", "Running")):
            break
        time.sleep(15)
    show = subprocess.run(
        ["dvc", "exp", "show", "--json"], capture_output=True, text=True, check=True
    ).stdout
    found: dict[str, dict] = {}
    _find_named(json.loads(show), set(names.values()), found)
    results: dict[str, dict | None] = {}
    notes: dict[str, str] = {}
    for vid, name in names.items():
        results[vid] = metrics_of(found[name]) if name in found else None
        if results[vid] is None:
            notes[vid] = f"experiment {name} failed or has no {METRICS_FILE} (dvc queue logs)"
    return results, notes


# --- the make-results protocol ---------------------------------------------------------------

RESULTS_WORK = Path("models/ablations")  # per variant: params.yaml, mvpnet.pt, train.json, plots
RESULTS_METRICS = Path("metrics/ablations")  # per variant: its `mvp results` metrics
RESULTS_METHODS = "initial,optimized"


def result_paths(tag: str | None = None) -> tuple[Path, Path, Path, Path, Path]:
    """(variants' work folder, their metrics folder, report, report's JSON, figure) of one set
    of ablations: the defaults above, or for ``tag`` ``models/ablations/<tag>/``,
    ``metrics/ablations/<tag>/`` and ``reports/ablations_results_<tag>.*``."""
    if tag is not None and not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", tag):
        raise SystemExit(f"ablations: --tag {tag!r}: use letters, digits, '_' and '-'")
    sfx = f"_{tag}" if tag else ""
    return (
        RESULTS_WORK / tag if tag else RESULTS_WORK,
        RESULTS_METRICS / tag if tag else RESULTS_METRICS,
        Path(f"reports/ablations_results{sfx}.md"),
        Path(f"reports/ablations_results{sfx}.json"),
        Path(f"reports/figures/ablations_results{sfx}.png"),
    )


def _detectors(results: dict[str, dict | None]) -> list[str]:
    """The detectors with per-trial counts in every variant's run, in the full model's order
    (a ``make results`` run of the full model also holds Contact-GraspNet's pass)."""
    runs = [m for m in results.values() if m is not None]
    return [
        d for d in runs[0].get("per_trial", {}) if all(d in m.get("per_trial", {}) for m in runs)
    ]


def variant_params(base: dict, settings: dict[str, str], extra: list[str]) -> dict:
    """``base`` (a parsed params.yaml) with the variant's ``model.*`` settings and ``extra``
    ``key=value`` overrides (values parsed as YAML) applied; ``base`` is not modified."""
    out = json.loads(json.dumps(base))
    for kv in [f"{k}={v}" for k, v in settings.items()] + list(extra):
        key, sep, value = kv.partition("=")
        if not sep or not key:
            raise SystemExit(f"ablations: --set {kv!r}: expected KEY=VALUE, e.g. train.epochs=4")
        *path, leaf = key.removeprefix("++").split(".")
        node = out
        for part in path:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise SystemExit(f"ablations: --set {kv!r}: {part!r} is not a params section")
        node[leaf] = yaml.safe_load(value)
    return out


def _same_file(path: Path, text: str) -> bool:
    return path.is_file() and path.read_text() == text


def run_results(
    extra: list[str],
    dry: bool,
    only: list[str] | None = None,
    params: Path = Path("params.yaml"),
    full_checkpoint: Path | None = None,
    samples: Path = Path("data/samples.zarr"),
    optima: Path = Path("data/optima.json"),
    full_metrics: Path | None = None,
    tag: str | None = None,
) -> tuple[dict[str, dict | None], dict[str, str], dict[str, dict | None]]:
    """Train and evaluate each variant on the ``make results`` protocol, one after another.

    ``full_metrics``: an ``mvp results`` run of the full model on the same params (e.g. ``make
    results``' ``metrics/results.json``), used instead of running it again; its trials are
    checked against every variant's when the tables pair them.  ``tag``: keep this set of
    variants apart (``result_paths``), e.g. one set per default.

    Returns (variant -> its results metrics or None, variant -> failure note, variant -> its
    train metrics or None).
    """
    work_root, metrics_root = result_paths(tag)[:2]
    base = yaml.safe_load(params.read_text()) or {}
    results: dict[str, dict | None] = {}
    notes: dict[str, str] = {}
    train: dict[str, dict | None] = {}
    if not dry:
        metrics_root.mkdir(parents=True, exist_ok=True)
    for vid, settings in variants(only).items():
        t0 = time.perf_counter()
        work = work_root / vid
        if not dry:
            work.mkdir(parents=True, exist_ok=True)
        text = yaml.safe_dump(variant_params(base, settings, extra), sort_keys=True)
        vparams, metrics = work / "params.yaml", metrics_root / f"{vid}.json"
        fresh = not _same_file(vparams, text)
        if fresh and not dry:  # other settings than the files there were made with: redo both
            for stale in (work / "mvpnet.pt", work / "train.json", metrics):
                stale.unlink(missing_ok=True)
            vparams.write_text(text)
        ckpt = work / "mvpnet.pt"
        if vid == "full" and full_metrics is not None:
            train_json = Path("metrics/train.json")
            if dry:
                print(f"+ cp {full_metrics} {metrics}", flush=True)
                continue
            text_full = full_metrics.read_text()
            if not _same_file(metrics, text_full):  # always the file named, never a stale copy
                with atomic_file(metrics) as tmp:
                    tmp.write_text(text_full)
        elif vid == "full" and full_checkpoint is not None:
            ckpt = full_checkpoint
            train_json = Path("metrics/train.json")
        else:
            train_json = work / "train.json"
            if not (ckpt.is_file() and train_json.is_file()):
                res = _run(
                    [
                        "mvp", "train", "--samples", str(samples), "--model-out", str(ckpt),
                        "--metrics", str(train_json), "--live-dir", str(work / "dvclive"),
                        "--params", str(vparams),
                    ],
                    dry,
                )  # fmt: skip
                if res is not None and res.returncode != 0:
                    results[vid], notes[vid] = None, f"mvp train exited {res.returncode}"
                    train[vid] = None
                    continue
        if not metrics.is_file():
            res = _run(
                [
                    "mvp", "results", "--checkpoint", str(ckpt), "--optima", str(optima),
                    "--samples", str(samples), "--metrics", str(metrics),
                    "--report", str(work / "results.md"), "--plots", str(work / "plots"),
                    "--methods", RESULTS_METHODS, "--cgn-trials", "0", "--params", str(vparams),
                ],
                dry,
            )  # fmt: skip
            if res is not None and res.returncode != 0:
                results[vid], notes[vid] = None, f"mvp results exited {res.returncode}"
                train[vid] = None
                continue
        if dry:
            continue
        results[vid] = json.loads(metrics.read_text())
        train[vid] = json.loads(train_json.read_text()) if train_json.is_file() else None
        print(f"ablation {vid}: {time.perf_counter() - t0:.0f} s", flush=True)
    return results, notes, train


def _diff(d: PairedDiff) -> str:
    return f"{d.diff:+.1f} [{d.low:+.1f}, {d.high:+.1f}]"


def paired_tables(
    results: dict[str, dict | None],
    train: dict[str, dict | None] | None = None,
    notes: dict[str, str] | None = None,
    bootstrap: int = 4000,
    figure: str = "figures/ablations_results.png",
) -> str:
    """Markdown of the ``results`` protocol: per detector and axis, a row per variant with its
    SR-5 per group, the paired ΔSR-5 against the full model and against the initial view (95 %
    bootstrap intervals over the shared trials), and the test translation error of its training.
    ``figure``: the forest plot, relative to the report.
    """
    train, notes = train or {}, notes or {}
    full = results.get("full")
    lines = [
        "# Ablations at power (paper §IV-D, the `make results` protocol)",
        "",
        "SR-5 in percent of the `optimized` view (MVPNet's relook). Every variant was trained on",
        "the same samples and run on the very same trials (`mvp results --methods "
        f"{RESULTS_METHODS}`); Δ are paired over those trials, 95 % bootstrap intervals. "
        "Generated by `scripts/ablations.py --protocol results`.",
    ]
    if full is None:
        return "\n".join([*lines, "", "The full model's run is missing: no paired rows."]) + "\n"
    lines += ["", f"![paired ΔSR-5 against the full model]({figure})"]
    dets = _detectors(results)
    for det in dets:
        for title, rows in AXES.values():
            lines += [
                "",
                f"## {title} — {det}",
                "",
                "| Variant | Similar SR-5 | Δ vs full | Δ vs initial | Novel SR-5 | Δ vs full "
                "| Δ vs initial | test Δt (cm) |",
                "|---|---|---|---|---|---|---|---|",
            ]
            for vid, label, _ in rows:
                m = results.get(vid)
                if m is None:
                    lines.append(f"| {label} | " + " | ".join(["–"] * 7) + " |")
                    continue
                cells = []
                for g in GROUPS:
                    sr = rates(m, det, "optimized")[(g, "sr5")]
                    cells.append(_fmt(sr, False))
                    if vid == "full":
                        cells.append("—")
                    else:
                        d, _ = paired_runs(
                            full, m, det, g, "optimized", "optimized", boot=bootstrap
                        )
                        cells.append(_diff(d["sr5"]))
                    d, _ = paired_runs(m, m, det, g, "initial", "optimized", boot=bootstrap)
                    cells.append(_diff(d["sr5"]))
                t = (train.get(vid) or {}).get("test", {}).get("trans_err_cm")
                cells.append(f"{t:.1f}" if isinstance(t, int | float) else "–")
                lines.append(f"| {label} | " + " | ".join(cells) + " |")
            init = rates(full, det, "initial")
            n = {g: len(full["per_trial"][det][g]["trial"]) for g in GROUPS}
            lines += [
                "",
                "Initial view, no relook: "
                + ", ".join(
                    f"{g} SR-5 {_fmt(init[(g, 'sr5')], False)} ({n[g]} trials)" for g in GROUPS
                )
                + ".",
            ]
            lines += _missing(rows, results, notes)
    return "\n".join(lines) + "\n"


def forest_plot(results: dict[str, dict | None], out: Path, bootstrap: int = 4000) -> Path | None:
    """Each variant's paired ΔSR-5 against the full model (95 % interval), one panel per
    detector × group: the figure of ``reports/ablations_results.md``.  None without the full
    model's run."""
    full = results.get("full")
    if full is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {vid: label for _, rows in AXES.values() for vid, label, _ in rows}
    vids = [v for v in results if v != "full" and results[v] is not None]
    dets = _detectors(results)
    fig, axes = plt.subplots(
        len(dets), len(GROUPS), figsize=(9, 1.0 + 0.45 * len(vids) * len(dets)), squeeze=False
    )
    for i, det in enumerate(dets):
        for j, g in enumerate(GROUPS):
            ax = axes[i][j]
            for y, vid in enumerate(vids):
                d = paired_runs(
                    full, results[vid], det, g, "optimized", "optimized", boot=bootstrap
                )
                d5 = d[0]["sr5"]
                colour = "tab:red" if d5.high < 0 else "tab:green" if d5.low > 0 else "tab:gray"
                ax.errorbar(
                    d5.diff,
                    y,
                    xerr=[[d5.diff - d5.low], [d5.high - d5.diff]],
                    fmt="o",
                    color=colour,
                    capsize=3,
                )
            ax.axvline(0.0, color="black", lw=0.8)
            ax.set_yticks(range(len(vids)), [labels.get(v, v) for v in vids] if j == 0 else [])
            ax.invert_yaxis()
            ax.set_title(f"{det}, {g}", fontsize=9)
            ax.set_xlabel("ΔSR-5 vs the full model (points, paired 95 %)", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--protocol",
        choices=("results", "evaluate"),
        default="evaluate",
        help="results: train + `mvp results` per variant, paired (make ablations); evaluate: "
        "one dvc experiment per variant, the evaluate stage's trials",
    )
    ap.add_argument(
        "--full-checkpoint",
        type=Path,
        default=None,
        help="results protocol: the full model's checkpoint, already trained (else trained)",
    )
    ap.add_argument("--params", type=Path, default=Path("params.yaml"), help="results protocol")
    ap.add_argument("--queue", action="store_true", help="dvc exp run --queue + dvc queue start")
    ap.add_argument("--jobs", type=int, default=1, help="parallel queue workers (--queue)")
    ap.add_argument(
        "--set",
        dest="extra",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra param for every variant (repeatable)",
    )
    ap.add_argument(
        "--only", action="append", default=None, metavar="VARIANT", help="run only these ids"
    )
    ap.add_argument(
        "--full-metrics",
        type=Path,
        default=None,
        help="results protocol: the full model's `mvp results` metrics on the same params "
        "(e.g. metrics/results.json after `make results`), instead of running it again",
    )
    ap.add_argument(
        "--tag",
        default=None,
        help="results protocol: keep this set apart, in models/ablations/TAG/, "
        "metrics/ablations/TAG/ and reports/ablations_results_TAG.*",
    )
    ap.add_argument("--detector", default="antipodal")
    ap.add_argument("--results", type=Path, default=Path("reports/ablations.json"))
    ap.add_argument("--report", type=Path, default=Path("reports/ablations.md"))
    ap.add_argument("--report-only", action="store_true", help="re-render from --results")
    ap.add_argument("--dry-run", action="store_true")
    a = ap.parse_args(argv)
    if a.protocol == "results":
        return main_results(a)
    if a.report_only:
        saved = json.loads(a.results.read_text())
        results, notes = saved["results"], saved.get("notes", {})
    elif a.queue:
        results, notes = run_queue(a.extra, a.jobs, a.dry_run, a.only)
    else:
        results, notes = run_sequential(a.extra, a.dry_run, a.only)
    if a.dry_run:
        return 0
    a.results.parent.mkdir(parents=True, exist_ok=True)
    a.results.write_text(json.dumps({"results": results, "notes": notes}, indent=1, sort_keys=True))
    a.report.write_text(ablation_tables(results, a.detector, notes=notes))
    print(
        f"ablations: {sum(v is not None for v in results.values())}/{len(results)} variants "
        f"-> {a.report}"
    )
    return 0 if all(v is not None for v in results.values()) else 1


def main_results(a: argparse.Namespace) -> int:
    _, metrics_root, report, results_json, figure = result_paths(a.tag)
    if a.report_only:
        saved = json.loads(results_json.read_text())
        results = {
            vid: json.loads((metrics_root / f"{vid}.json").read_text())
            if (metrics_root / f"{vid}.json").is_file()
            else None
            for vid in saved["variants"]
        }
        train, notes = saved["train"], saved.get("notes", {})
    else:
        for flag, path in (
            ("--full-checkpoint", a.full_checkpoint),
            ("--full-metrics", a.full_metrics),
        ):
            if path is not None and not path.is_file():
                raise SystemExit(f"ablations: {flag} {path}: no such file")
        if a.full_metrics is not None:
            try:
                per_trial = json.loads(a.full_metrics.read_text()).get("per_trial")
            except (json.JSONDecodeError, AttributeError):
                per_trial = None
            if not per_trial:
                raise SystemExit(
                    f"ablations: --full-metrics {a.full_metrics}: not an `mvp results` metrics "
                    "file with per-trial counts; run `make results` or drop the flag"
                )
        results, notes, train = run_results(
            a.extra, a.dry_run, a.only, a.params, a.full_checkpoint,
            full_metrics=a.full_metrics, tag=a.tag,
        )  # fmt: skip
        if a.dry_run:
            return 0
    try:
        md = paired_tables(results, train, notes, figure=f"figures/{figure.name}")
    except MvpError as err:
        raise SystemExit(f"ablations: {err}") from None
    slim = {
        vid: {"test": (t or {}).get("test"), "n_train": (t or {}).get("n_train")}
        for vid, t in train.items()
    }
    results_json.write_text(
        json.dumps({"variants": list(results), "train": slim, "notes": notes}, indent=1)
    )
    report.write_text(md)
    fig = forest_plot(results, figure)
    print(
        f"ablations: {sum(v is not None for v in results.values())}/{len(results)} variants "
        f"-> {report}" + (f", {fig}" if fig else "")
    )
    return 0 if all(v is not None for v in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
