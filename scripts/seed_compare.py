"""Two designs, several training seeds each, on the same trials: B's seed mean − A's seed mean.

``compare_runs.py`` pairs two networks on the same trials; its interval covers the trials, not
the training. Retraining the default network with another ``train.seed`` moves its SR-5 by 2-4
points on the same 1000 trials per group (docs/label_neighbourhood.md, "The default network
reseeded"), as much as the differences between designs. This script takes each design's runs
(one ``mvp results`` metrics file per training seed, all on the same trials) and prints, per
detector and group, each run's SR-5, and the difference of the seed means with a two-level
bootstrap interval: trials and, per design, seeds (:func:`seed_mean_diff`)::

    python scripts/seed_compare.py --a A_SEED0.json A_SEED1.json ... --b B_SEED0.json ... \\
        [--method optimized] [--method-a optimized]

A design given one run has no seed spread in the interval; the script says so.
``--paired-seeds``: the two designs' k-th runs share a training seed (B is A stopped earlier,
say), so the seeds are resampled jointly and the interval is the spread of the per-seed
differences.

``--share NAME[=FILE]`` (repeatable) also prints the share of NAME's gain over initial (the
label's, the oracle's: methods that run no network) that each design's seed mean realises
(:func:`seed_mean_share`), NAME's rows read from FILE (a run on the same trials) or else from
each design's first run; ``--b`` alone, without ``--a``, prints only the shares and each run's
gain::

    python scripts/seed_compare.py --b S0.json S1.json S2.json \\
        --share label=metrics/share_trials/label/results_0-999.json \\
        --share oracle=metrics/share_trials/run2000/results.json
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402
from pipeline.metrics import TOP_N, PairedDiff, paired_rows, share_interval  # noqa: E402


def _c5_by_trial(run: dict, det: str, group: str, m: str) -> dict[int, int]:
    """{trial: method ``m``'s SR-5 count} of one run, the trials where ``m`` applied."""
    t = run["per_trial"][det][group]
    return {k: c for k, c in zip(t["trial"], t["c5"][m], strict=True) if c is not None}


def _resampled_mean(x: np.ndarray, idx: np.ndarray, pick: np.ndarray) -> np.ndarray:
    """(boot,) means over the runs: each run's rows ``x`` (runs, trials) averaged over the
    trials ``idx`` (boot, trials), then the runs drawn by ``pick`` (boot, runs) averaged."""
    means = np.stack([r[idx].mean(axis=1) for r in x], axis=1)  # (boot, runs)
    return np.take_along_axis(means, pick, 1).mean(1)


def seed_mean_diff(
    a_runs: Sequence[dict],
    b_runs: Sequence[dict],
    det: str,
    group: str,
    ma: str,
    mb: str,
    top_n: int = TOP_N,
    boot: int = 4000,
    paired: bool = False,
) -> tuple[PairedDiff, np.ndarray, np.ndarray, int]:
    """SR-5 of B's method averaged over B's runs (training seeds) − A's over A's, same trials.

    Every run is checked against ``a_runs[0]`` by ``metrics.paired_rows``, which refuses other
    trials; the trials where every run's method applied are used.  The interval is a two-level
    bootstrap: each resample draws the trials (the same indices for every run) and,
    independently per design, its runs with replacement, so the spread between retrained
    networks is in it, not only the trials'.  With n runs the seed part is (n − 1) / n of the
    runs' variance, so a few seeds give a slightly narrow interval; a design with one run adds
    none.  ``paired``: A's and B's k-th runs share their training seed (B is, e.g., A's run
    stopped earlier, the same initial weights and batches), so each resample draws one set of
    seeds for both designs and the interval holds the spread of the per-seed differences, not of
    each design's seeds.  Returns the difference, each run's SR-5 (%) on the shared trials (A's,
    B's), and the number of trials.
    """
    if not a_runs or not b_runs:
        raise MvpError("each design needs at least one run (one per training seed)")
    if paired and len(a_runs) != len(b_runs):
        raise MvpError(
            f"--paired-seeds: A has {len(a_runs)} runs and B {len(b_runs)}; give one run per "
            "seed to each, in the same seed order"
        )
    per_run: list[dict[int, int]] = []
    for runs, m in ((a_runs, ma), (b_runs, mb)):
        for run in runs:
            paired_rows(a_runs[0], run, det, group, ["initial"], [m])  # the same trials, or raise
            per_run.append(_c5_by_trial(run, det, group, m))
    shared = sorted(set.intersection(*(set(r) for r in per_run)))
    if not shared:
        raise MvpError(f"{det}/{group}: no trial ran the method in every run")
    x = np.array([[r[k] for k in shared] for r in per_run], dtype=np.float64) / top_n
    xa, xb = x[: len(a_runs)], x[len(a_runs) :]
    rng = np.random.default_rng([2, len(shared), len(a_runs), len(b_runs)])
    idx = rng.integers(0, len(shared), size=(boot, len(shared)))
    pick_a = rng.integers(0, len(xa), size=(boot, len(xa)))
    pick_b = pick_a if paired else rng.integers(0, len(xb), size=(boot, len(xb)))
    d = _resampled_mean(xb, idx, pick_b) - _resampled_mean(xa, idx, pick_a)
    lo, hi = np.percentile(100.0 * d, [2.5, 97.5])
    diff = PairedDiff(100.0 * float(xb.mean() - xa.mean()), float(lo), float(hi))
    return diff, 100.0 * xa.mean(axis=1), 100.0 * xb.mean(axis=1), len(shared)


def seed_mean_share(
    ref_run: dict,
    runs: Sequence[dict],
    det: str,
    group: str,
    ref: str,
    mb: str,
    top_n: int = TOP_N,
    boot: int = 4000,
) -> tuple[PairedDiff | None, np.ndarray, int]:
    """The share (%) of ``ref_run``'s ``ref`` gain over initial that the runs' seed mean realises.

    share = mean over runs of mean(mb − initial) / mean(ref − initial), on the trials where
    every run's ``mb`` and the reference applied (each run checked against ``ref_run`` by
    ``metrics.paired_rows``, which refuses other trials).  The interval is the two-level
    bootstrap of :func:`seed_mean_diff`: the trials (the same indices for the numerators and the
    denominator) and the runs with replacement; a resample whose reference gain is <= 0 counts
    as ±inf by its numerator's sign, as in ``metrics.paired_share``.  None when the reference
    gains nothing on these trials.  Also returns each run's gain over initial (SR-5 points) and
    the number of trials.
    """
    if not runs:
        raise MvpError("the share needs at least one run (one per training seed)")

    def gain(run: dict, m: str) -> dict[int, int]:  # m − initial, trial by trial
        c, i = _c5_by_trial(run, det, group, m), _c5_by_trial(run, det, group, "initial")
        return {k: v - i[k] for k, v in c.items()}

    per_run: list[dict[int, int]] = []
    for run in runs:
        paired_rows(ref_run, run, det, group, ["initial", ref], [mb])  # the same trials, or raise
        per_run.append(gain(run, mb))
    den_of = gain(ref_run, ref)
    shared = sorted(set(den_of).intersection(*(set(r) for r in per_run)))
    if not shared:
        raise MvpError(f"{det}/{group}: no trial ran {ref} in the reference and {mb} in every run")
    num = np.array([[r[k] for k in shared] for r in per_run], dtype=np.float64) / top_n
    den = np.array([den_of[k] for k in shared], dtype=np.float64) / top_n
    gains = 100.0 * num.mean(axis=1)
    if den.mean() <= 0:
        return None, gains, len(shared)
    rng = np.random.default_rng([3, len(shared), len(runs)])
    idx = rng.integers(0, len(shared), size=(boot, len(shared)))
    pick = rng.integers(0, len(runs), size=(boot, len(runs)))
    lo, hi = share_interval(_resampled_mean(num, idx, pick), den[idx].mean(axis=1))
    share = PairedDiff(100.0 * float(num.mean() / den.mean()), lo, hi)
    return share, gains, len(shared)


def _share_refs(specs: Sequence[str]) -> list[tuple[str, dict | None]]:
    """``NAME`` or ``NAME=FILE`` of ``--share``: the method and its run (None: each design's)."""
    refs: list[tuple[str, dict | None]] = []
    for spec in specs:
        name, _, path = spec.partition("=")
        if not name:
            raise MvpError(f"--share {spec!r}: give NAME or NAME=FILE (e.g. label=results.json)")
        if not path:
            refs.append((name, None))
            continue
        try:
            refs.append((name, json.loads(Path(path).read_text())))
        except (OSError, json.JSONDecodeError) as err:
            raise MvpError(
                f"--share {spec}: cannot read {path} as a metrics file ({err})"
            ) from None
    return refs


def _print_shares(
    name: str,
    runs: Sequence[dict],
    refs: Sequence[tuple[str, dict | None]],
    method: str,
    top_n: int,
    boot: int,
) -> None:
    for ref, ref_run in refs:
        print(
            f"\n{name}'s seed mean ({len(runs)} run(s)) {method}: share of {ref}'s gain over"
            " initial (SR-5, 95 % two-level bootstrap)"
        )
        print(
            "| Detector | Group | runs' gain over initial | seed-mean gain | share % [CI] | trials |"
        )
        print("|---|---|---|---|---|---|")
        base = ref_run if ref_run is not None else runs[0]
        for det in runs[0].get("per_trial", {}):
            for group in runs[0]["per_trial"][det]:
                if group not in base.get("per_trial", {}).get(det, {}):
                    continue
                if ref not in base["per_trial"][det][group]["c5"]:
                    print(f"| {det} | {group} | — | — | — (no {ref} rows) | 0 |")
                    continue
                sh, gains, n = seed_mean_share(base, runs, det, group, ref, method, top_n, boot)
                each = " / ".join(f"{g:+.1f}" for g in gains)
                cell = (
                    "— (the reference gains nothing)"
                    if sh is None
                    else (f"{sh.diff:.0f} [{sh.low:.0f}, {sh.high:.0f}]")
                )
                print(f"| {det} | {group} | {each} | {gains.mean():+.1f} | {cell} | {n} |")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", type=Path, nargs="+", default=[], help="design A: a run per seed")
    ap.add_argument("--b", type=Path, nargs="+", required=True, help="design B: a run per seed")
    ap.add_argument("--method", default="optimized", help="B's method (and A's by default)")
    ap.add_argument("--method-a", default=None)
    ap.add_argument("--top-n", type=int, default=5)
    ap.add_argument("--bootstrap", type=int, default=4000)
    ap.add_argument(
        "--paired-seeds",
        action="store_true",
        help="A's and B's k-th runs share a training seed (B: A's runs stopped earlier, say): "
        "resample the seeds jointly",
    )
    ap.add_argument(
        "--share",
        action="append",
        default=[],
        metavar="NAME[=FILE]",
        help="also print the share of NAME's gain over initial that each design's seed mean realises",
    )
    args = ap.parse_args(argv)
    a, b = ([json.loads(p.read_text()) for p in ps] for ps in (args.a, args.b))
    ma = args.method_a or args.method
    refs = _share_refs(args.share)
    if not a:
        if not refs:
            raise MvpError("give --a A_RUNS... to compare two designs, or --share to print shares")
        _print_shares("B", b, refs, args.method, args.top_n, args.bootstrap)
        return
    print(
        f"B ({len(b)} run(s)) {args.method} − A ({len(a)} run(s)) {ma}: difference of the seed means,"
        " SR-5 points, 95 % two-level bootstrap (trials and seeds"
        + (
            ", paired by seed: each design's k-th run shares its training seed)"
            if args.paired_seeds
            else ")"
        )
    )
    print("| Detector | Group | A's runs SR-5 | B's runs SR-5 | ΔSR-5 [CI] | trials |")
    print("|---|---|---|---|---|---|")
    n_pairs = 0
    for det in a[0].get("per_trial", {}):
        for group in a[0]["per_trial"][det]:
            if any(group not in r.get("per_trial", {}).get(det, {}) for r in a + b):
                continue
            d, sa, sb, n = seed_mean_diff(
                a, b, det, group, ma, args.method, args.top_n, args.bootstrap, args.paired_seeds
            )
            runs = [" / ".join(f"{v:.1f}" for v in s) for s in (sa, sb)]
            cell = f"{d.diff:+.1f} [{d.low:+.1f}, {d.high:+.1f}]"
            print(f"| {det} | {group} | {runs[0]} | {runs[1]} | {cell} | {n} |")
            n_pairs += 1
    if not n_pairs:
        raise MvpError("no detector and group in every run's per_trial counts")
    for name, runs in (("A", a), ("B", b)):
        if len(runs) == 1:
            print(
                f"\n{name} has one run: its training seeds' spread is not in the interval"
                " (none is needed for a method that runs no network, e.g. initial)."
            )
    for name, runs, m in (("A", a, ma), ("B", b, args.method)):
        if m != "initial":  # the base of every share: nothing to print
            _print_shares(name, runs, refs, m, args.top_n, args.bootstrap)


if __name__ == "__main__":
    try:
        main()
    except MvpError as err:
        sys.exit(f"seed_compare: {err}")
