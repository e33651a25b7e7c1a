"""Test error per epoch for the training recipes tried on the default samples, and what each
buys in physics (issue 15, item 2: "until its test error is flat over the last epochs").

Every recipe here trained on the committed 6000-sample store (5400 train / 600 test, the same
600 test samples; the smaller-input run's store holds the same scenes and labels with 512
points and a 64² mask). Reads each run's per-epoch test translation error (its DVCLive
``test/trans_err_cm.tsv``, committed), its ``mvp train`` metrics, and, where one was run, its
``mvp results`` metrics on the headline's trials (MVPNet − initial and − the default model,
SR-5, paired bootstrap, antipodal detector). Prints the table and draws the figure::

    python scripts/epoch_curve.py --out reports/figures/fig_epochs.png

The records: docs/results.md, "The 6000-sample default: 5 epochs", "A faster learning-rate
decay" and "A higher learning rate, and smaller inputs for eight epochs".
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from committed_figure import cli, save_png  # noqa: E402

from pipeline.errors import MvpError  # noqa: E402
from pipeline.metrics import paired_runs  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RESULTS = "metrics/results.json"  # the headline run: the default model's relook


@dataclass(frozen=True)
class Recipe:
    label: str
    curve: str  # per-epoch test translation error (step, cm), relative to the repository
    train: str  # mvp train --metrics
    results: str | None  # mvp results --metrics on the headline's trials (initial, optimized)


#: the committed runs on the default samples, the default first
RECIPES = (
    Recipe("default: 5 epochs, x0.7 each, lr 5e-4", "dvclive/train/plots/metrics/test/trans_err_cm.tsv",
           "metrics/train.json", DEFAULT_RESULTS),
    Recipe("train.gamma 0.5", "metrics/schedule/test_trans_err_cm_gamma05.tsv",
           "metrics/schedule/train_gamma05.json", None),
    Recipe("train.lr 1e-3", "metrics/schedule/test_trans_err_cm_lr0.001.tsv",
           "metrics/schedule/train_lr0.001.json", None),
    Recipe("train.lr 2e-3", "metrics/schedule/test_trans_err_cm_lr0.002.tsv",
           "metrics/schedule/train_lr0.002.json", None),
    Recipe("8 epochs, x0.7 every 2", "metrics/bestview6k/test_trans_err_cm_s0.tsv",
           "metrics/bestview6k/train_s0.json", "metrics/bestview6k/results_s0.json"),
    Recipe("8 epochs, 512 points, 64² mask", "metrics/small8/test_trans_err_cm.tsv",
           "metrics/small8/train.json", "metrics/small8/results.json"),
    Recipe("8 epochs, 512 points, 64² mask, train.seed 1",
           "metrics/small8/test_trans_err_cm_s1.tsv", "metrics/small8/train_s1.json",
           "metrics/small8/results_s1.json"),
)  # fmt: skip

GROUPS = ("similar", "novel")


def read_curve(path: Path) -> list[float]:
    """The per-epoch values of a DVCLive ``step<TAB>value`` file, in step order."""
    rows = path.read_text().split("\n")[1:]
    pts = sorted((int(s), float(v)) for s, v in (r.split("\t") for r in rows if r.strip()))
    if [s for s, _ in pts] != list(range(len(pts))):
        raise MvpError(f"{path}: steps {[s for s, _ in pts]} are not 0, 1, 2, ...")
    return [v for _, v in pts]


def load(recipe: Recipe, root: Path = ROOT, detector: str = "antipodal") -> dict:
    """One recipe's figures: its curve, final test cm and, with a results run, {group: {"initial":
    PairedDiff, "default": PairedDiff}} of SR-5 (its optimized − the other run's method)."""
    try:
        curve = read_curve(root / recipe.curve)
        tr = json.loads((root / recipe.train).read_text())
        res = None if recipe.results is None else json.loads((root / recipe.results).read_text())
        base = None if res is None else json.loads((root / DEFAULT_RESULTS).read_text())
    except FileNotFoundError as err:
        raise MvpError(f"{err.filename}: missing; it is a committed metrics file") from None
    final = float(tr["test"]["trans_err_cm"])
    if abs(curve[-1] - final) > 1e-9:
        raise MvpError(f"{recipe.curve}: ends at {curve[-1]} cm, {recipe.train} says {final}")
    out = {"curve": curve, "test_cm": final, "n_train": int(tr["n_train"]), "gains": None}
    if res is not None:
        out["gains"] = {
            g: {
                "initial": paired_runs(res, res, detector, g, "initial", "optimized")[0]["sr5"],
                "default": paired_runs(base, res, detector, g, "optimized", "optimized")[0]["sr5"],
            }
            for g in GROUPS
        }
    return out


def last_change(curve: list[float]) -> float:
    """The last epoch's change of the test error, as a fraction of the epoch before's."""
    return (curve[-1] - curve[-2]) / curve[-2]


def _ci(d) -> str:
    return f"{d.diff:+.1f} [{d.low:+.1f}, {d.high:+.1f}]"


def table(rows: list[tuple[Recipe, dict]]) -> str:
    out = [
        "| recipe | epochs | sample passes | test (cm) | last epoch | − initial, similar |"
        " − initial, novel | − default, similar | − default, novel |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r, f in rows:
        c = f["curve"]
        cells = ["—"] * 4
        if f["gains"] is not None:
            cells = [_ci(f["gains"][g][k]) for k in ("initial", "default") for g in GROUPS]
            if r.results == DEFAULT_RESULTS:
                cells[2:] = ["(itself)"] * 2
        out.append(
            f"| {r.label} | {len(c)} | {len(c) * f['n_train']} | {f['test_cm']:.2f} | "
            f"{100 * last_change(c):+.1f} % | " + " | ".join(cells) + " |"
        )
    return "\n".join(out)


def plot(rows: list[tuple[Recipe, dict]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (r, f) in enumerate(rows):
        c = f["curve"]
        kw = dict(color=colours[i % len(colours)], label=r.label)
        axes[0].plot(range(1, len(c) + 1), c, marker="o", markersize=4, **kw)
        if f["gains"] is None:
            continue
        for ax, g in zip(axes[1:], GROUPS, strict=True):
            d = f["gains"][g]["initial"]
            ax.errorbar(f["test_cm"], d.diff, yerr=[[d.diff - d.low], [d.high - d.diff]],
                        marker="s", capsize=3, linestyle="none", **kw)  # fmt: skip
    axes[0].set_xlabel("epoch")
    axes[0].set_ylabel("test translation error (cm, the same 600 test samples)")
    axes[0].legend(fontsize=7)
    for ax, g in zip(axes[1:], GROUPS, strict=True):
        ax.axhline(0, color="grey", lw=0.8)  # novel objects' target: the interval above it
        ax.set_xlabel("final test translation error (cm)")
        ax.set_ylabel(f"MVPNet − initial, SR-5 points ({g}, antipodal)")
        ax.invert_xaxis()  # better fits to the right
    axes[1].axhline(8, color="grey", lw=0.8, ls="--")  # similar objects' target: +8
    fig.suptitle(
        "Training recipes on the default samples: the test error per epoch, and the relook's gain"
        " on the headline's trials (paired 95 % intervals)"
    )
    fig.tight_layout()
    save_png(fig, out)


def main(argv: list[str] | None = None) -> None:
    cli(__doc__, lambda: [(r, load(r)) for r in RECIPES], table, plot, argv)


if __name__ == "__main__":
    try:
        main()
    except MvpError as err:
        sys.exit(f"epoch_curve: {err}")
