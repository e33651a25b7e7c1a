"""Pair two ``mvp results`` / ``mvp evaluate`` runs on the same trials: B's method − A's method.

Two designs (e.g. a model trained on Eq. 1 labels and one trained on yaw-binned labels,
docs/yaw_labels.md) are compared on the very same trials. The same params and seed give the same
scenes and initial views whatever the model. Each run's ``per_trial`` counts are matched by
(group, trial). The script checks that the two runs agree on the object and on the ``initial``
view's outcomes, which shows they were the same trials, then prints the paired bootstrap of the
difference::

    python scripts/compare_runs.py A.json B.json --method optimized [--method-a optimized]

``--share REF`` (repeatable) also prints the share of A's REF gain over initial that B's method
realises (``metrics.paired_runs_share``): a new model's run of ``initial,optimized`` against the
label and oracle of a committed run, on the same trials, without running them again::

    python scripts/compare_runs.py metrics/results.json new.json --share label --share oracle
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402
from pipeline.metrics import paired_runs, paired_runs_share  # noqa: E402


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--method", default="optimized", help="B's method (and A's by default)")
    ap.add_argument("--method-a", default=None)
    ap.add_argument("--top-n", type=int, default=5)
    ap.add_argument("--bootstrap", type=int, default=4000)
    ap.add_argument(
        "--share",
        action="append",
        default=[],
        metavar="REF",
        help="also print the share of A's REF gain over initial realised by B's method",
    )
    args = ap.parse_args()
    a, b = (json.loads(p.read_text()) for p in (args.a, args.b))
    ma = args.method_a or args.method
    print(f"B ({args.b}) {args.method} − A ({args.a}) {ma}, paired, 95 % CI, SR points")
    print("| Detector | Group | ΔSR-5 [CI] | ΔSR-1 [CI] | trials |")
    print("|---|---|---|---|---|")
    pairs: list[tuple[str, str]] = []  # (detector, group) in both runs
    for det in a.get("per_trial", {}):
        for group in a["per_trial"][det]:
            if group not in b.get("per_trial", {}).get(det, {}):
                continue
            d, n = paired_runs(a, b, det, group, ma, args.method, args.top_n, args.bootstrap)
            cell = [f"{d[k].diff:+.1f} [{d[k].low:+.1f}, {d[k].high:+.1f}]" for k in ("sr5", "sr1")]
            print(f"| {det} | {group} | {cell[0]} | {cell[1]} | {n} |")
            pairs.append((det, group))
    if not pairs:
        missing = [str(p) for p, run in ((args.a, a), (args.b, b)) if not run.get("per_trial")]
        raise MvpError(
            f"no detector and group in both runs' per_trial counts ({', '.join(missing) or 'none'}"
            " without any); rerun with the current mvp results / mvp evaluate, which store them"
        )
    for ref in args.share:
        print(
            f"\nshare of A's {ref} gain over initial realised by B's {args.method} (SR-5, 95 % CI)"
        )
        print("| Detector | Group | share % [CI] | trials |")
        print("|---|---|---|---|")
        for det, group in pairs:
            if ref not in a["per_trial"][det][group]["c5"]:
                print(f"| {det} | {group} | — (A did not run {ref}) | 0 |")
                continue
            sh, n = paired_runs_share(
                a, b, det, group, ref, args.method, args.top_n, args.bootstrap
            )
            cell = (
                "— (A's reference gains nothing)"
                if sh is None
                else (f"{sh.diff:.0f} [{sh.low:.0f}, {sh.high:.0f}]")
            )
            print(f"| {det} | {group} | {cell} | {n} |")


if __name__ == "__main__":
    try:
        main()
    except MvpError as err:
        sys.exit(f"compare_runs: {err}")
