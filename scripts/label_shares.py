"""The oracle's gain each label design holds, and how much of it the networks trained on it realise.

For Eq. 1's label and the two re-ranked ones (``samples.label: eq1_admissible``, the best
admissible ranked view; ``eq1_nearest``, the one nearest the optimum; docs/admissible_labels.md):
the share (%) of the headline's oracle gain over initial (SR-5, antipodal detector, the
headline's 400 trials per group, paired 95 % bootstrap) that the label itself realises, as its
relook (``label``, ``label_admissible``, ``label_nearest``), and that each committed network
trained on it realises (``optimized``). Prints the table and draws the figure::

    python scripts/label_shares.py --out reports/figures/fig_label_shares.png

Every run named here was made on the headline's trials (the same params and seed), which
``paired_runs_share`` checks from their initial outcomes.
"""

from __future__ import annotations

import functools
import json
import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from committed_figure import cli, save_png  # noqa: E402

from pipeline.errors import MvpError  # noqa: E402
from pipeline.metrics import paired_runs_share  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HEADLINE = "metrics/results.json"  # its oracle is every share's reference
DESIGNS = ("eq1", "eq1_admissible", "eq1_nearest")
GROUPS = ("similar", "novel")


@dataclass(frozen=True)
class Share:
    design: str  # one of DESIGNS
    label: str
    results: str  # an mvp results metrics file on the headline's trials
    method: str  # the relook whose share is read: the label's own, or "optimized"


#: the label relooks, then the committed networks (README, "Labels re-ranked where the world
#: forbids the optimum")
SHARES = (
    Share("eq1", "label", HEADLINE, "label"),
    Share("eq1_admissible", "label", "metrics/nearest/label_results.json", "label_admissible"),
    Share("eq1_nearest", "label", "metrics/nearest/label_results.json", "label_nearest"),
    Share("eq1", "6k (the default)", HEADLINE, "optimized"),
    Share("eq1", "11k small, seed 0", "metrics/small11k/results.json", "optimized"),
    Share("eq1", "11k small, seed 1", "metrics/small11k/results_s1.json", "optimized"),
    Share("eq1_admissible", "6k, seed 0", "metrics/admissible/results.json", "optimized"),
    Share("eq1_admissible", "6k, seed 1", "metrics/admissible/results_s1.json", "optimized"),
    Share("eq1_admissible", "11k small, seed 0", "metrics/admissible11k/results.json", "optimized"),
    Share("eq1_admissible", "11k small, seed 1", "metrics/admissible11k/results_s1.json",
          "optimized"),
    Share("eq1_nearest", "6k, seed 0", "metrics/nearest/results.json", "optimized"),
    Share("eq1_nearest", "6k, seed 1", "metrics/nearest/results_s1.json", "optimized"),
    Share("eq1_nearest", "11k small, seed 0", "metrics/nearest11k/results.json", "optimized"),
    Share("eq1_nearest", "6k, half at wall poses", "metrics/wall/results.json", "optimized"),
)  # fmt: skip


def _marker(s: Share) -> str:
    """The figure's marker: the label, or the network's samples (6000, 11 000, a wall share)."""
    if s.method != "optimized":
        return "D"
    return "^" if "small" in s.label else ("s" if "wall" in s.label else "o")


@functools.cache  # the headline is every row's reference: read it once (never mutated)
def _read(rel: str, root: Path) -> dict:
    try:
        return json.loads((root / rel).read_text())
    except FileNotFoundError as err:
        raise MvpError(f"{err.filename}: missing; it is a committed metrics file") from None


def load(s: Share, root: Path = ROOT, detector: str = "antipodal") -> dict:
    """{group: PairedDiff} of the share (%) of the headline's oracle gain ``s`` realises."""
    a, b = _read(HEADLINE, root), _read(s.results, root)
    out = {}
    for g in GROUPS:
        d, _ = paired_runs_share(a, b, detector, g, "oracle", s.method)
        if d is None:
            raise MvpError(f"{HEADLINE}: its oracle gains nothing on {g} objects")
        out[g] = d
    return out


def table(rows: list[tuple[Share, dict]]) -> str:
    out = [
        "| label design | label or network | run | oracle share, similar | oracle share, novel |",
        "|---|---|---|---|---|",
    ]
    for s, f in rows:
        cells = [f"{f[g].diff:.0f} [{f[g].low:.0f}, {f[g].high:.0f}]" for g in GROUPS]
        what = "the label" if s.method != "optimized" else s.label
        out.append(f"| {s.design} | {what} | {s.results} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def plot(rows: list[tuple[Share, dict]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    lo, hi = -60, 180  # the axis; an interval beyond it is drawn to its edge
    for ax, g in zip(axes, GROUPS, strict=True):
        for k, design in enumerate(DESIGNS):
            mine = [(s, f) for s, f in rows if s.design == design]
            for i, (s, f) in enumerate(mine):
                x = k + 0.12 * (i - (len(mine) - 1) / 2)
                d = f[g]
                y0, y1 = max(d.low, lo), min(d.high, hi)
                is_label = s.method != "optimized"
                kw = dict(
                    color="black" if is_label else "tab:blue",
                    marker=_marker(s),
                    markersize=8 if is_label else 6,
                    mfc="white" if is_label else "tab:blue",
                    linestyle="none",
                )
                ax.errorbar(x, d.diff, yerr=[[d.diff - y0], [y1 - d.diff]], capsize=3, **kw)
        ax.axhline(80, color="grey", lw=0.8, ls="--")  # issue 15's target
        ax.axhline(0, color="grey", lw=0.8)
        ax.set_xticks(range(len(DESIGNS)), DESIGNS)
        ax.set_ylim(lo, hi)
        ax.set_title(f"{g} objects (antipodal)")
    axes[0].set_ylabel("share of the oracle's SR-5 gain over initial (%)")
    handles = [
        plt.Line2D([], [], color="black", marker="D", mfc="white", ls="none", label="the label"),
        plt.Line2D([], [], color="tab:blue", marker="o", ls="none", label="network, 6000 samples"),
        plt.Line2D(
            [], [], color="tab:blue", marker="^", ls="none",
            label="network, 11 000 samples, 512 points, 64² mask",
        ),
        plt.Line2D(
            [], [], color="tab:blue", marker="s", ls="none",
            label="network, 6000 samples, half at wall poses",
        ),
        plt.Line2D([], [], color="grey", ls="--", label="issue 15's 80 %"),
    ]  # fmt: skip
    axes[0].legend(handles=handles, loc="lower left", fontsize=8)
    fig.suptitle(
        "Labels that hold more of the oracle's gain, networks that realise less of it "
        "(headline trials, paired 95 % intervals)"
    )
    fig.tight_layout()
    save_png(fig, out)


def main(argv: list[str] | None = None) -> None:
    cli(__doc__, lambda: [(s, load(s)) for s in SHARES], table, plot, argv)


if __name__ == "__main__":
    try:
        main()
    except MvpError as err:
        sys.exit(f"label_shares: {err}")
