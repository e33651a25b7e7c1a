"""The training budget over training seeds: 2, 5 and 8 epochs, and 152 samples per object for 3.

Every run trained with the default recipe but ``train.epochs`` (and, for 8, ``train.step_size:
2``), one run per ``train.seed``, on the committed 6000-sample store (5400 train / 600 test) or,
for the 11k design, on the 11 000-sample store (9900 train; ``samples.count: 11000``, its first
6000 scenes the committed store's), and ran ``mvp results --methods initial,optimized`` on the same trials of
``metrics/share_trials/run2000/params.yaml``; the trials every run shares (0-999 of each group)
are used. For each design the script prints, per group, each seed's SR-5 and its difference
from the 5-epoch run of the same seed, and the difference of the seed means with the two-level
bootstrap of ``seed_compare.py`` (trials and seeds, unpaired: only the 2-epoch runs are their 5-epoch runs' prefix,
which ``seed_compare.py --paired-seeds`` uses); and the
share of the label's and the oracle's gain that each design's seed mean realises; and, per
group, how many objects read below zero (each object's SR-5 difference pooled over its trials
and the seeds) with a two-sided sign test, to say whether a difference is broad or a few
objects'. With
``--out`` it draws the figure::

    python scripts/training_budget.py --out reports/figures/fig_training_budget.png

The record: docs/results.md, "Two epochs, and 152 samples per object at the default's cost, in
physics" and "2, 5 and 8 epochs, and 152 samples per object, on four training seeds".
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from committed_figure import cli, save_png  # noqa: E402
from seed_compare import seed_mean_diff, seed_mean_share  # noqa: E402

from pipeline.errors import MvpError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
T, L = "metrics/training_budget", "metrics/label_neighbourhood"

BASE = "5 epochs (the default)"
#: {design: {train.seed: mvp results metrics}}, the default (BASE) the reference
RUNS = {
    BASE: {0: "metrics/share_trials/run2000/results.json", 1: f"{L}/default_train1.json",
        2: f"{L}/default_train2.json", 3: f"{L}/default_train3.json"},
    "2 epochs": {0: f"{T}/epoch2/results.json", 1: f"{T}/epoch2_s1/results.json",
        2: f"{T}/epoch2_s2/results.json", 3: f"{T}/epoch2_s3/results.json"},
    "8 epochs": {0: f"{T}/epochs8/results.json", 1: f"{T}/epochs8_s1/results.json",
                 2: f"{T}/epochs8_s2/results.json", 3: f"{T}/epochs8_s3/results.json"},
    "11k samples, 3 epochs": {0: f"{T}/samples11k_e3/results.json",
                              1: f"{T}/samples11k_e3_s1/results.json",
                              2: f"{T}/samples11k_e3_s2/results.json",
                              3: f"{T}/samples11k_e3_s3/results.json"},
}  # fmt: skip
#: the references of the shares: runs of the methods that use no network, on the same trials
SHARES = {"label": "metrics/share_trials/label/results_0-999.json",
          "oracle": "metrics/share_trials/run2000/results.json"}  # fmt: skip
DETECTOR = "antipodal"
GROUPS = ("similar", "novel")


def _read(rel: str, root: Path) -> dict:
    try:
        return json.loads((root / rel).read_text())
    except FileNotFoundError:
        raise MvpError(f"{rel}: missing; it is a committed metrics file") from None


def by_object(a_runs: list[dict], b_runs: list[dict], group: str) -> tuple[int, int, int, float]:
    """(objects whose mean SR-5 difference B − A is below zero, above zero, all objects, the
    two-sided sign test's p over the objects that are not level): each object's trials pooled
    over the seeds, the k-th runs paired (the same seed), on the trials every run ran."""

    def rows(run: dict) -> dict[int, tuple[str, int]]:
        t = run["per_trial"][DETECTOR][group]
        return {
            k: (o, c)
            for k, o, c in zip(t["trial"], t["object"], t["c5"]["optimized"], strict=True)
            if c is not None
        }

    ra, rb = [rows(r) for r in a_runs], [rows(r) for r in b_runs]
    shared = set.intersection(*(set(r) for r in ra + rb))
    diffs: dict[str, list[int]] = defaultdict(list)
    for a, b in zip(ra, rb, strict=True):
        for k in sorted(shared):
            if a[k][0] != b[k][0]:
                raise MvpError(
                    f"trial {k} of {group}: object {b[k][0]} in one run, {a[k][0]} in another"
                )
            diffs[a[k][0]].append(b[k][1] - a[k][1])
    means = np.array([np.mean(v) for v in diffs.values()])
    below, above = int((means < 0).sum()), int((means > 0).sum())
    p = float(stats.binomtest(below, below + above).pvalue) if below + above else 1.0
    return below, above, len(means), p


def load(root: Path = ROOT, boot: int = 4000) -> dict:
    """{"diff": {design: {group: (PairedDiff, base SR-5 per seed, SR-5 per seed, seeds, trials)}},
    "share": {design: {group: {ref: PairedDiff | None}}}, "objects": {design: {group:
    by_object(...)}}} for every design, the default included in the shares only."""
    runs = {e: {s: _read(p, root) for s, p in by.items()} for e, by in RUNS.items()}
    refs = {k: _read(p, root) for k, p in SHARES.items()}
    out: dict = {"diff": {}, "share": {}, "objects": {}}
    for e, by in runs.items():
        seeds = sorted(by)
        out["share"][e] = {
            g: {
                k: seed_mean_share(ref, [by[s] for s in seeds], DETECTOR, g, k, "optimized",
                                   boot=boot)[0]
                for k, ref in refs.items()
            }
            for g in GROUPS
        }  # fmt: skip
        if e == BASE:
            continue
        if not set(seeds) <= set(runs[BASE]):
            raise MvpError(f"{e}: seeds {seeds}, but the default's runs have {sorted(runs[BASE])}")
        a = [runs[BASE][s] for s in seeds]  # the default retrained with the same seeds
        b = [by[s] for s in seeds]
        out["diff"][e], out["objects"][e] = {}, {}
        for g in GROUPS:
            d, sa, sb, n = seed_mean_diff(a, b, DETECTOR, g, "optimized", "optimized", boot=boot)
            out["diff"][e][g] = (d, sa, sb, seeds, n)
            out["objects"][e][g] = by_object(a, b, g)
    return out


def _ci(d, fmt: str = "+.1f") -> str:
    return "—" if d is None else f"{d.diff:{fmt}} [{d.low:{fmt}}, {d.high:{fmt}}]"


def table(f: dict) -> str:
    out = [
        "| design | group | seeds | SR-5, the default | SR-5 | − the default, each seed |"
        " seed means − the default [CI] | trials |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e, by in f["diff"].items():
        for g, (d, sa, sb, seeds, n) in by.items():
            each = " / ".join(f"{b - a:+.1f}" for a, b in zip(sa, sb, strict=True))
            out.append(
                f"| {e} | {g} | {', '.join(map(str, seeds))} | "
                + " / ".join(f"{x:.1f}" for x in sa) + " | "
                + " / ".join(f"{x:.1f}" for x in sb) + f" | {each} | {_ci(d)} | {n} |"
            )  # fmt: skip
    out += ["", "| design | group | share of the label's gain % | share of the oracle's gain % |",
            "|---|---|---|---|"]  # fmt: skip
    for e in f["share"]:
        for g, sh in f["share"][e].items():
            out.append(f"| {e} | {g} | {_ci(sh['label'], '.0f')} | {_ci(sh['oracle'], '.0f')} |")
    out += ["", "| design | group | objects below / above the default (seeds pooled) | sign test p |",
            "|---|---|---|---|"]  # fmt: skip
    for e, by in f["objects"].items():
        for g, (below, above, n, p) in by.items():
            out.append(f"| {e} | {g} | {below} / {above} of {n} | {p:.3f} |")
    return "\n".join(out)


def plot(f: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    designs = list(f["share"])  # the default first, as RUNS lists them
    x_of = {d: i for i, d in enumerate(designs)}
    ticks = [d.replace(" (the default)", "\n(the default)").replace(", ", ",\n") for d in designs]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    seed_colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    last = designs[-1]
    for ax, g in zip(axes[:2], GROUPS, strict=True):
        ax.axhline(0, color="grey", lw=0.8)
        ax.plot(x_of[BASE], 0, "D", mfc="none", color="black", ms=7, label="the reference")
        for e, by in f["diff"].items():
            d, sa, sb, seeds, _ = by[g]
            x = x_of[e]
            for j, (s, a, b) in enumerate(zip(seeds, sa, sb, strict=True)):
                ax.plot(x + 0.08 * (j - 1.5), b - a, "o", color=seed_colours[s], alpha=0.7,
                        label=f"train.seed {s}" if e == last else None)  # fmt: skip
            ax.errorbar(x, d.diff, yerr=[[d.diff - d.low], [d.high - d.diff]], marker="s",
                        color="black", capsize=4, ms=7, linestyle="none",
                        label="seed mean, 95 % CI" if e == last else None)  # fmt: skip
        ax.set_xticks(range(len(designs)), ticks, fontsize=8)
        ax.set_ylabel(f"SR-5 points against the default, same seed ({g})")
        ax.set_title(f"{g} objects, antipodal")
    axes[0].legend(fontsize=7, loc="upper left", ncol=2)
    ax = axes[2]
    ax.axhline(80, color="grey", lw=0.8, ls="--")  # issue 15's target
    for k, (ref, marker) in enumerate((("label", "o"), ("oracle", "s"))):
        for i, g in enumerate(GROUPS):
            ds = [f["share"][e][g][ref] for e in designs]
            x = [x_of[e] + 0.1 * (2 * k + i - 1.5) for e in designs]
            ax.errorbar(x, [d.diff for d in ds],
                        yerr=[[d.diff - d.low for d in ds], [d.high - d.diff for d in ds]],
                        marker=marker, capsize=3, linestyle="none", mfc="none" if g == "novel" else None,
                        label=f"{ref}'s gain, {g}")  # fmt: skip
    ax.set_xticks(range(len(designs)), ticks, fontsize=8)
    ax.set_ylabel("share of the gain over initial realised (%, seed mean)")
    ax.set_title("shares (dashed: the 80 % target)")
    ax.legend(fontsize=7)
    fig.suptitle(
        "Training budgets, one run per training seed, on trials 0-999 of each group"
        " (two-level bootstrap: trials and seeds)"
    )
    fig.tight_layout()
    save_png(fig, out)


def main(argv: list[str] | None = None) -> None:
    cli(__doc__, load, table, plot, argv)


if __name__ == "__main__":
    try:
        main()
    except MvpError as err:
        sys.exit(f"training_budget: {err}")
