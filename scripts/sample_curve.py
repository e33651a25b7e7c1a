"""Test error and the relook's SR-5 gain against the number of training samples (issue 15, item 4).

Reads committed runs of the best-view default recipe (world frame, ``train.lambda_rot: 0.1``) at
2700, 5400 and 9900 training samples, and one of it on smaller inputs (512 points, a 64² mask): each run's ``mvp train`` metrics (the test translation
error, on that store's own test split) and its ``mvp results`` metrics (MVPNet − initial, SR-5,
paired bootstrap over its own trials, antipodal detector). Prints the table and draws the
figure::

    python scripts/sample_curve.py --out reports/figures/fig_samples.png

Runs on different CPUs (the Xeon of session 14 against the AVX2 EPYC of the others) render
different views, so only runs of one machine share their trials; each point's interval is its
own run's paired interval against its own initial views.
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


@dataclass(frozen=True)
class Run:
    label: str
    train: str  # mvp train --metrics, relative to the repository
    results: str  # mvp results --metrics (initial and optimized at least)
    epochs: int
    machine: str  # "epyc" | "xeon"
    small: bool = False  # samples.n_points 512 and samples.mask_size 64 (the default: 1024, 96)


#: the committed best-view runs (README, "Grasping at power"; docs/results.md, "6000 samples ...")
RUNS = (
    Run("3k, seed 0 (sessions 15-20 default)", "metrics/bestview3k_epyc/train.json",
        "metrics/bestview3k_epyc/results.json", 8, "epyc"),
    Run("3k, train.seed 1", "metrics/seed1/train.json", "metrics/seed1/results.json", 8, "epyc"),
    Run("6k, seed 0", "metrics/bestview6k/train_s0.json", "metrics/bestview6k/results_s0.json",
        8, "epyc"),
    Run("6k, train.seed 1", "metrics/bestview6k/train_s1.json",
        "metrics/bestview6k/results_s1.json", 8, "epyc"),
    Run("6k, 5 epochs (default since session 21)", "metrics/train.json", "metrics/results.json",
        5, "epyc"),
    Run("11k, 5 epochs (session 25)", "metrics/default11k/train.json",
        "metrics/default11k/results.json", 5, "epyc"),
    Run("11k, 8 epochs, 512 points, 64² mask (session 33)", "metrics/small11k/train.json",
        "metrics/small11k/results.json", 8, "epyc", small=True),
    Run("11k, 8 epochs, 512 points, 64² mask, train.seed 1", "metrics/small11k/train_s1.json",
        "metrics/small11k/results_s1.json", 8, "epyc", small=True),
    Run("3k (Xeon)", "metrics/bestview3k/train.json", "metrics/bestview3k/results.json", 8, "xeon"),
    Run("10k (Xeon)", "metrics/bestview10k/train.json", "metrics/bestview10k/results.json", 8,
        "xeon"),
)  # fmt: skip

GROUPS = ("similar", "novel")


def load(run: Run, root: Path = ROOT, detector: str = "antipodal") -> dict:
    """One run's figures: n_train, test cm, and {group: PairedDiff of SR-5} (optimized − initial)."""
    try:
        tr = json.loads((root / run.train).read_text())
        res = json.loads((root / run.results).read_text())
    except FileNotFoundError as err:
        raise MvpError(f"{err.filename}: missing; it is a committed metrics file") from None
    gains = {}
    for g in GROUPS:
        d, _ = paired_runs(res, res, detector, g, "initial", "optimized")
        gains[g] = d["sr5"]
    return {"n_train": int(tr["n_train"]), "test_cm": float(tr["test"]["trans_err_cm"]), **gains}


def table(rows: list[tuple[Run, dict]]) -> str:
    out = [
        "| run | training samples | epochs | machine | test (cm) | − initial, similar |"
        " − initial, novel |",
        "|---|---|---|---|---|---|---|",
    ]
    for run, f in rows:
        cells = [f"{f[g].diff:+.1f} [{f[g].low:+.1f}, {f[g].high:+.1f}]" for g in GROUPS]
        out.append(
            f"| {run.label} | {f['n_train']} | {run.epochs} | {run.machine} | {f['test_cm']:.1f} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(out)


def plot(rows: list[tuple[Run, dict]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    colour = {"epyc": "tab:blue", "xeon": "tab:orange"}
    for i, (run, f) in enumerate(rows):
        # spread the runs of one sample count apart, so their intervals do not overlap
        same = [k for k, (_, o) in enumerate(rows) if o["n_train"] == f["n_train"]]
        x = f["n_train"] * (1 + 0.04 * (same.index(i) - (len(same) - 1) / 2))
        marker = "^" if run.small else "o" if run.epochs == 8 else "s"
        kw = dict(color=colour[run.machine], marker=marker, linestyle="none", markersize=7)
        axes[0].plot(x, f["test_cm"], **kw)
        for ax, g in zip(axes[1:], GROUPS, strict=True):
            d = f[g]
            ax.errorbar(x, d.diff, yerr=[[d.diff - d.low], [d.high - d.diff]], capsize=3, **kw)
    axes[0].set_ylabel("test translation error (cm)")
    for ax in axes[1:]:
        ax.axhline(0, color="grey", lw=0.8)  # novel objects' target: the interval above it
    axes[1].axhline(8, color="grey", lw=0.8, ls="--")  # similar objects' target: +8
    for ax, g in zip(axes[1:], GROUPS, strict=True):
        ax.set_ylabel(f"MVPNet − initial, SR-5 points ({g}, antipodal)")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xticks([2700, 5400, 9900], ["2700", "5400", "9900"])
        ax.minorticks_off()
        ax.set_xlabel("training samples (best-view labels, world frame)")
    handles = [
        plt.Line2D([], [], color="tab:blue", marker="o", ls="none", label="EPYC, 8 epochs"),
        plt.Line2D([], [], color="tab:blue", marker="s", ls="none", label="EPYC, 5 epochs"),
        plt.Line2D(
            [],
            [],
            color="tab:blue",
            marker="^",
            ls="none",
            label="EPYC, 8 epochs, 512 points, 64² mask",
        ),
        plt.Line2D([], [], color="tab:orange", marker="o", ls="none", label="Xeon, 8 epochs"),
        plt.Line2D([], [], color="grey", ls="--", label="issue 15's +8 (similar objects)"),
    ]
    axes[1].legend(handles=handles, loc="lower right", fontsize=8)
    fig.suptitle("More training samples: test error and the relook's gain (paired 95 % intervals)")
    fig.tight_layout()
    save_png(fig, out)


def main(argv: list[str] | None = None) -> None:
    cli(__doc__, lambda: [(r, load(r)) for r in RUNS], table, plot, argv)


if __name__ == "__main__":
    try:
        main()
    except MvpError as err:
        sys.exit(f"sample_curve: {err}")
