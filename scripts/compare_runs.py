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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402
from pipeline.metrics import paired_runs  # noqa: E402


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
    rows = 0
    for det in a.get("per_trial", {}):
        for group in a["per_trial"][det]:
            if group not in b.get("per_trial", {}).get(det, {}):
                continue
            d, n = paired_runs(a, b, det, group, ma, args.method, args.top_n, args.bootstrap)
            cell = [f"{d[k].diff:+.1f} [{d[k].low:+.1f}, {d[k].high:+.1f}]" for k in ("sr5", "sr1")]
            print(f"| {det} | {group} | {cell[0]} | {cell[1]} | {n} |")
            rows += 1
    if not rows:
        missing = [str(p) for p, run in ((args.a, a), (args.b, b)) if not run.get("per_trial")]
        raise MvpError(
            f"no detector and group in both runs' per_trial counts ({', '.join(missing) or 'none'}"
            " without any); rerun with the current mvp results / mvp evaluate, which store them"
        )


if __name__ == "__main__":
    try:
        main()
    except MvpError as err:
        sys.exit(f"compare_runs: {err}")
