"""How an ``mvp results`` run's gains and shares narrow with the number of trials.

Trials are keyed by their index (``Stream.EVALUATE``, group, trial), so a run of N trials per
group holds every shorter run's trials as its first ones: the headline's 400 are the first 400 of
a 4000-trial run on the same params and seed. For each prefix length n this takes, per group,
the paired SR-5 gain of ``--method`` and of ``--ref`` over initial and the share of the ref's
gain the method realises (``metrics.paired_share``, the interval ``mvp results`` reports), on the
first n trials; and from the longest prefix, the trials a share interval of ±``--half-width``
points would need at the 1/√n rate::

    python scripts/share_by_trials.py RUN.json [MORE.json ...] --n 400,800,1600,4000 \\
        [--method optimized] [--ref oracle] [--detector antipodal] \\
        [--json OUT.json] [--plot OUT.png]

Several runs are joined trial by trial first: a run of N trials and its continuation
(``mvp results --first-trial N``, on the same params, model and optima) read as one longer run.
Their trial numbers must not overlap, and together they must be 0..n-1. ``--joined OUT.json``
writes the joined per-trial counts (``--n`` may then be left out), which
``scripts/compare_runs.py`` pairs with another run's, e.g. a ``label`` run on the same trials.

The bootstrap draws its own resamples, so an interval's bounds differ from those ``mvp results``
printed for the same trials by a point or two (the headline's novel share: [20, 113] here,
[22, 112] there); the point values are the same.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402
from pipeline.evaluation.aggregate import finite  # noqa: E402  (inf bounds -> None for JSON)
from pipeline.metrics import TrialCounts, paired_bootstrap, paired_share  # noqa: E402


def counts(run: dict, det: str, group: str, method: str) -> tuple[np.ndarray, np.ndarray]:
    """One method's per-trial (c1, c5) in trial order, -1 where it did not apply."""
    try:
        t = run["per_trial"][det][group]
    except KeyError:
        raise MvpError(
            f"{det}/{group}: the run has no per_trial counts; rerun mvp results"
        ) from None
    if method not in t["c5"]:
        raise MvpError(f"{det}/{group}: method {method!r} not in the run ({sorted(t['c5'])})")
    order = np.argsort(np.asarray(t["trial"]), kind="stable")
    if not np.array_equal(np.asarray(t["trial"])[order], np.arange(len(order))):
        raise MvpError(f"{det}/{group}: trials are not 0..n-1; a prefix would not be a shorter run")
    c1, c5 = (
        np.array([-1 if v is None else v for v in t[k][method]], dtype=np.int64)[order]
        for k in ("c1", "c5")
    )
    return c1, c5


def join(runs: list[dict]) -> dict:
    """The per-trial counts of several runs of the same trials' series as one run's: trials
    0..N-1 and their continuation ``--first-trial N``.  Detectors, groups and methods must match;
    a trial in two runs is an error (the same trial twice would narrow the interval falsely)."""
    if len(runs) == 1:
        return runs[0]
    out: dict = {}
    first = runs[0]["per_trial"]
    for det, groups in first.items():
        out[det] = {}
        for group, t in groups.items():
            merged = {"trial": [], "object": [], **{k: {m: [] for m in t[k]} for k in ("c1", "c5")}}
            for k, run in enumerate(runs):
                try:
                    u = run["per_trial"][det][group]
                except KeyError:
                    raise MvpError(f"run {k + 1}: no per_trial counts for {det}/{group}") from None
                if sorted(u["c5"]) != sorted(merged["c5"]):
                    raise MvpError(
                        f"run {k + 1}: {det}/{group} has methods {sorted(u['c5'])}, run 1 has "
                        f"{sorted(merged['c5'])}; join runs of the same --methods"
                    )
                merged["trial"] += u["trial"]
                merged["object"] += u["object"]
                for key in ("c1", "c5"):
                    for m in merged[key]:
                        merged[key][m] += u[key][m]
            seen = np.asarray(merged["trial"])
            if len(np.unique(seen)) != len(seen):
                raise MvpError(f"{det}/{group}: the runs share trials; join disjoint ranges")
            out[det][group] = merged
    return {"per_trial": out}


def _prefix(cs: list[tuple[np.ndarray, np.ndarray]], n: int, top_n: int) -> list[TrialCounts]:
    """The first n trials, less those where a method did not apply (as mvp results pairs)."""
    ok = np.all([c5[:n] >= 0 for _, c5 in cs], axis=0)
    return [TrialCounts(c1[:n][ok], c5[:n][ok], top_n) for c1, c5 in cs]


def by_trials(
    run: dict,
    ns: list[int],
    *,
    det: str = "antipodal",
    method: str = "optimized",
    ref: str = "oracle",
    top_n: int = 5,
    bootstrap: int = 4000,
    half_width: float = 10.0,
) -> dict:
    """{group: {"rows": [...], "needed_for_half_width": int | None}}, one row per prefix n."""
    out: dict = {}
    for group in run["per_trial"][det]:
        cs = [counts(run, det, group, k) for k in ("initial", method, ref)]
        have = len(cs[0][1])
        bad = [n for n in ns if not 1 <= n <= have]
        if bad:
            raise MvpError(f"--n {bad}: {det}/{group} has {have} trials; use 1..{have}")
        rows = []
        for n in ns:
            b, mn, rn = _prefix(cs, n, top_n)
            rng = np.random.default_rng([2, n])
            gm = paired_bootstrap(b, mn, rng, bootstrap)["sr5"]
            gr = paired_bootstrap(b, rn, rng, bootstrap)["sr5"]
            sh = paired_share(b, mn, rn, rng, bootstrap)
            rows.append(
                {
                    "trials": n,
                    "paired": len(b.c5),
                    f"{method}_gain": [gm.diff, gm.low, gm.high],
                    f"{ref}_gain": [gr.diff, gr.low, gr.high],
                    "share": None if sh is None else finite([sh.diff, sh.low, sh.high]),
                }
            )
        last = rows[-1]["share"]
        needed = None
        if last is not None and None not in last:
            w = (last[2] - last[1]) / 2
            needed = int(np.ceil(ns[-1] * (w / half_width) ** 2))
        out[group] = {"rows": rows, "needed_for_half_width": needed}
    return out


def plot(res: dict, path: Path, method: str, ref: str, target: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    colours = {"similar": "tab:blue", "novel": "tab:orange"}
    for gi, (group, g) in enumerate(res.items()):
        c = colours.get(group, f"C{gi}")
        n = np.array([row["trials"] for row in g["rows"]])
        for key, style in ((f"{method}_gain", "-"), (f"{ref}_gain", "--")):
            v = np.array([row[key] for row in g["rows"]])
            axes[0].plot(
                n,
                v[:, 0],
                style,
                color=c,
                marker="o",
                ms=3,
                label=f"{group}: {key.removesuffix('_gain')} − initial",
            )
            axes[0].fill_between(n, v[:, 1], v[:, 2], color=c, alpha=0.12)
        s = np.array(
            [
                [np.nan if v is None else v for v in (row["share"] or [None] * 3)]
                for row in g["rows"]
            ]
        )
        axes[1].plot(n, s[:, 0], color=c, marker="o", ms=3, label=group)
        axes[1].fill_between(n, s[:, 1], s[:, 2], color=c, alpha=0.15)
    axes[0].axhline(0, color="k", lw=0.6)
    axes[0].set(xscale="log", xlabel="trials per group", ylabel="SR-5 gain over initial (points)")
    axes[0].legend(fontsize=7)
    if target is not None:
        axes[1].axhline(target, color="k", ls=":", lw=1, label=f"target {target:g} %")
    axes[1].set(
        xscale="log",
        xlabel="trials per group",
        ylabel=f"share of {ref}'s gain (%)",
        title="paired 95 % interval",
    )
    axes[1].legend(fontsize=7)
    ns = sorted({row["trials"] for g in res.values() for row in g["rows"]})
    for ax in axes:
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.minorticks_off()
        ax.tick_params(axis="x", labelrotation=45, labelsize=8)
    fig.suptitle(
        "an unbounded interval (a reference gain not above zero) is left undrawn", fontsize=8
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "run",
        type=Path,
        nargs="+",
        help="metrics JSON of mvp results (with per_trial counts); several: joined trial by trial",
    )
    ap.add_argument("--n", default=None, help="comma-separated prefix lengths, e.g. 400,4000")
    ap.add_argument("--method", default="optimized")
    ap.add_argument("--ref", default="oracle")
    ap.add_argument("--detector", default="antipodal")
    ap.add_argument("--top-n", type=int, default=5)
    ap.add_argument("--bootstrap", type=int, default=4000)
    ap.add_argument("--half-width", type=float, default=10.0)
    ap.add_argument("--target", type=float, default=80.0, help="share line on the figure")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--plot", type=Path, default=None)
    ap.add_argument(
        "--joined", type=Path, default=None, help="write the runs' joined per-trial counts here"
    )
    args = ap.parse_args()
    if args.n is None and args.joined is None:
        raise MvpError("give --n (prefix lengths, e.g. 400,4000) or --joined OUT.json, or both")
    run = join([json.loads(path.read_text()) for path in args.run])
    if args.joined:
        cmd = "python scripts/share_by_trials.py " + " ".join(sys.argv[1:])
        args.joined.write_text(json.dumps({"command": cmd, "per_trial": run["per_trial"]}) + "\n")
    if args.n is None:
        return
    try:
        ns = sorted({int(v) for v in args.n.split(",") if v.strip()})
    except ValueError:
        raise MvpError(f"--n {args.n!r}: give comma-separated integers, e.g. 400,4000") from None
    res = by_trials(
        run,
        ns,
        det=args.detector,
        method=args.method,
        ref=args.ref,
        top_n=args.top_n,
        bootstrap=args.bootstrap,
        half_width=args.half_width,
    )

    def _num(v):
        return "∞" if v is None else f"{v:.0f}"

    def cell(v):
        return "—" if v is None else f"{v[0]:+.1f} [{v[1]:+.1f}, {v[2]:+.1f}]"

    print(f"{args.detector}: {args.method} and {args.ref} − initial (SR-5 points), share (%)")
    print(f"| group | trials | {args.method} | {args.ref} | share |")
    print("|---|---|---|---|---|")
    for group, g in res.items():
        for row in g["rows"]:
            sh = row["share"]
            share = "—" if sh is None else "{} [{}, {}]".format(*(_num(v) for v in sh))
            print(
                f"| {group} | {row['trials']} | {cell(row[f'{args.method}_gain'])} | "
                f"{cell(row[f'{args.ref}_gain'])} | {share} |"
            )
        print(f"  {group}: ±{args.half_width:g}-point share needs ~{g['needed_for_half_width']}")
    if args.json:
        cmd = "python scripts/share_by_trials.py " + " ".join(sys.argv[1:])
        args.json.write_text(json.dumps({"command": cmd, "groups": res}, indent=1) + "\n")
    if args.plot:
        plot(res, args.plot, args.method, args.ref, args.target)


if __name__ == "__main__":
    try:
        main()
    except MvpError as err:
        sys.exit(f"error: {err}")
