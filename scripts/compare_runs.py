"""Pair two ``mvp results`` / ``mvp evaluate`` runs on the same trials: B's method − A's method.

Two designs (e.g. a model trained on Eq. 1 labels and one trained on yaw-binned labels,
docs/yaw_labels.md) are compared on the very same trials. The same params and seed give the same
scenes and initial views whatever the model. Each run's ``per_trial`` counts are matched by
(group, trial). The script checks that the two runs agree on the object and on the ``initial``
view's outcomes, which shows they were the same trials, then prints the paired bootstrap of the
difference::

    python scripts/compare_runs.py A.json B.json --method optimized [--method-a optimized]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402
from pipeline.metrics import TrialCounts, paired_bootstrap  # noqa: E402


def paired(a: dict, b: dict, det: str, group: str, ma: str, mb: str, top_n: int, boot: int):
    """{"sr1"/"sr5": PairedDiff} of B.mb − A.ma over the trials both ran, and their number."""
    try:
        ta, tb = a["per_trial"][det][group], b["per_trial"][det][group]
    except KeyError:
        raise MvpError(f"{det}/{group}: a run has no per_trial counts; rerun it") from None
    ia = {t: i for i, t in enumerate(ta["trial"])}
    if ma not in ta["c5"] or mb not in tb["c5"]:
        raise MvpError(f"{det}/{group}: method {ma!r} not in run A or {mb!r} not in run B")
    rows = []
    for j, t in enumerate(tb["trial"]):
        i = ia.get(t)
        if i is None:
            continue
        if ta["object"][i] != tb["object"][j] or any(
            ta[k]["initial"][i] != tb[k]["initial"][j] for k in ("c1", "c5")
        ):
            raise MvpError(
                f"{det}/{group} trial {t}: the runs differ in the object or the initial view's "
                "outcomes; they are not the same trials (same params and seed?)"
            )
        if ta["c5"][ma][i] is None or tb["c5"][mb][j] is None:
            continue  # the method did not apply to this trial in one of the runs
        rows.append((ta["c1"][ma][i], ta["c5"][ma][i], tb["c1"][mb][j], tb["c5"][mb][j]))
    if not rows:
        raise MvpError(f"{det}/{group}: no trial ran {ma} in A and {mb} in B")
    r = np.array(rows, dtype=np.int64)
    ca, cb = TrialCounts(r[:, 0], r[:, 1], top_n), TrialCounts(r[:, 2], r[:, 3], top_n)
    rng = np.random.default_rng([0, len(r)])
    return paired_bootstrap(ca, cb, rng, boot), len(r)


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--method", default="optimized", help="B's method (and A's by default)")
    ap.add_argument("--method-a", default=None)
    ap.add_argument("--top-n", type=int, default=5)
    ap.add_argument("--bootstrap", type=int, default=4000)
    args = ap.parse_args()
    a, b = (json.loads(p.read_text()) for p in (args.a, args.b))
    ma = args.method_a or args.method
    print(f"B ({args.b}) {args.method} − A ({args.a}) {ma}, paired, 95 % CI, SR points")
    print("| Detector | Group | ΔSR-5 [CI] | ΔSR-1 [CI] | trials |")
    print("|---|---|---|---|---|")
    for det in a.get("per_trial", {}):
        for group in a["per_trial"][det]:
            if group not in b.get("per_trial", {}).get(det, {}):
                continue
            d, n = paired(a, b, det, group, ma, args.method, args.top_n, args.bootstrap)
            cell = [f"{d[k].diff:+.1f} [{d[k].low:+.1f}, {d[k].high:+.1f}]" for k in ("sr5", "sr1")]
            print(f"| {det} | {group} | {cell[0]} | {cell[1]} | {n} |")


if __name__ == "__main__":
    try:
        main()
    except MvpError as err:
        sys.exit(f"compare_runs: {err}")
