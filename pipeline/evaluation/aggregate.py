"""Aggregation: trial results -> the metrics dict (SR per method, the deciding intervals).

Shape (``metrics/evaluate.json`` and ``metrics/results.json``)::

    {det: {group: {method: {sr1, sr5, travel_m, decision_s}}},
     "ci": {det: {group: {
         method: {sr1: {diff, low, high}, sr5: ...},         # method - initial (paired)
         "optimized-<m>": {sr1: ..., sr5: ...},               # m in DECISIVE (paired)
         "share_<ref>": {share, low, high, trials} | None}}}, # ref in SHARES (% of its gain)
     "coverage": {group: {method: trials}}, "per_object": {det: {group: {object: {method: sr5}}}},
     "per_trial": {det: {group: {"trial": [t], "object": [id], "c1"/"c5": {method: [n | None]}}}},
     "per_trial_view": {group: {"trial": [t], "object": [id], "obj_pose": [(7,)],
                                "clamp": [reason | None], "label_error_m": [m | None],
                                "pose": {method: [(7,) | None]}}},  # where each method looked
     "correlation", "reasons", "clamps", "label_error_m", "declutter", "timing"}

A method absent from a trial (``label`` without an optimum, ``world_mean`` without a training
offset) is left out of that trial's pairs; a method absent from every trial of a group has no
row there.  SR in %, differences in percentage points, 95 % paired-bootstrap percentile bounds.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from pipeline.config import Params
from pipeline.evaluation.relook import CLAMP_REASONS, METHODS
from pipeline.evaluation.trial import TrialResult
from pipeline.evaluation.world import GROUPS
from pipeline.rng import Stream, item_rng

# optimized - each, paired
DECISIVE = (
    "random",
    "heuristic",
    "world_mean",
    "label",
    "label_yaw",
    "label_world",
    "label_admissible",
    "label_nearest",
)
# the share of their gain MVPNet realises
SHARES = ("oracle", "label", "label_yaw", "label_world", "label_admissible", "label_nearest")
# paired contrasts between two references, a - b: the other label designs against Eq. 1's, and
# a model.critic checkpoint's chosen view against its regressed one (docs/critic.md)
CONTRASTS = (
    ("label_yaw", "label"),
    ("label_world", "label"),
    ("label_yaw", "label_world"),
    ("label_admissible", "label"),
    ("label_nearest", "label"),
    ("label_admissible", "label_nearest"),
    ("critic", "optimized"),
)


def method_counts(results: Sequence[TrialResult], method: str, detector: str, top_n: int):
    from pipeline.metrics import counts_from_outcomes

    return counts_from_outcomes([r.views[method].outcomes[detector] for r in results], top_n)


def ran(r: TrialResult, detector: str) -> TrialResult | None:
    """``r`` with only the views ``detector`` ran on (None when it ran on none): a detector may
    run on fewer methods and trials than the others (``results.cgn_trials``)."""
    views = {m: v for m, v in r.views.items() if detector in v.outcomes}
    if not views:
        return None
    extra = [v for v in r.extra if detector in v.outcomes]
    return dataclasses.replace(r, views=views, extra=extra)


def _both(rs: Sequence[TrialResult], *methods: str) -> list[TrialResult]:
    return [r for r in rs if all(m in r.views for m in methods)]


def _diff(boot: dict) -> dict:
    return {k: {"diff": v.diff, "low": v.low, "high": v.high} for k, v in boot.items()}


def aggregate(results: Sequence[TrialResult], declutter: Sequence[dict], params: Params) -> dict:
    """Metrics dict (see the module doc) from trial results and declutter rounds."""
    from pipeline.metrics import paired_bootstrap, paired_share, spearman, sr1, sr5

    ev = params.evaluate
    out: dict[str, Any] = {}
    ci: dict[str, Any] = {}
    corr: dict[str, Any] = {}
    reasons: dict[str, Any] = {}
    per_object: dict[str, Any] = {}
    per_trial: dict[str, Any] = {}
    coverage: dict[str, Any] = {}
    for det in ev.detectors:
        out[det], ci[det], reasons[det], per_object[det], per_trial[det] = {}, {}, {}, {}, {}
        det_results = [x for x in (ran(r, det) for r in results) if x is not None]
        for group in GROUPS:
            rs = [r for r in det_results if r.group == group]
            if not rs:
                continue
            out[det][group], ci[det][group], reasons[det][group] = {}, {}, {}
            methods = [m for m in METHODS if any(m in r.views for r in rs)]
            # the first detector's (every trial and method); a later one may run on fewer
            coverage.setdefault(group, {m: sum(m in r.views for r in rs) for m in methods})

            def stream(*name: Any, _det=det, _group=group):
                return item_rng(params.seed, Stream.EVALUATE, "bootstrap", _det, _group, *name)

            for m in methods:
                with_m = _both(rs, m)
                c = method_counts(with_m, m, det, ev.top_n)
                out[det][group][m] = {
                    "sr1": sr1(c),
                    "sr5": sr5(c),
                    "travel_m": float(np.mean([r.views[m].travel_m for r in with_m])),
                    "decision_s": float(np.mean([r.views[m].decision_s for r in with_m])),
                }
                reasons[det][group][m] = dict(
                    sorted(Counter(x for r in with_m for x in r.views[m].reasons[det]).items())
                )
                if m != "initial":
                    pair = _both(rs, "initial", m)
                    boot = paired_bootstrap(
                        method_counts(pair, "initial", det, ev.top_n),
                        method_counts(pair, m, det, ev.top_n),
                        stream(m),
                        ev.bootstrap,
                    )
                    ci[det][group][m] = _diff(boot)
            for m in DECISIVE:
                pair = _both(rs, "optimized", m)
                if m not in methods or not pair:
                    continue
                boot = paired_bootstrap(
                    method_counts(pair, m, det, ev.top_n),
                    method_counts(pair, "optimized", det, ev.top_n),
                    stream(f"optimized-{m}"),
                    ev.bootstrap,
                )
                ci[det][group][f"optimized-{m}"] = _diff(boot)
            for a, b in CONTRASTS:
                pair = _both(rs, a, b)
                if a not in methods or b not in methods or not pair:
                    continue
                boot = paired_bootstrap(
                    method_counts(pair, b, det, ev.top_n),
                    method_counts(pair, a, det, ev.top_n),
                    stream(f"{a}-{b}"),
                    ev.bootstrap,
                )
                ci[det][group][f"{a}-{b}"] = _diff(boot)
            for ref in SHARES:
                trio = _both(rs, "initial", "optimized", ref)
                if ref not in methods or not trio:
                    continue
                share = paired_share(
                    method_counts(trio, "initial", det, ev.top_n),
                    method_counts(trio, "optimized", det, ev.top_n),
                    method_counts(trio, ref, det, ev.top_n),
                    stream("share", ref),
                    ev.bootstrap,
                )
                ci[det][group][f"share_{ref}"] = (
                    None
                    if share is None
                    else {
                        "share": share.diff,
                        "low": share.low,
                        "high": share.high,
                        "trials": len(trio),
                    }
                )
            objs: dict[str, dict[str, list[float]]] = {}
            for r in rs:
                for m, v in r.views.items():
                    objs.setdefault(r.object_id, {}).setdefault(m, []).append(
                        sum(v.outcomes[det]) / ev.top_n
                    )
            per_object[det][group] = {
                o: {m: 100.0 * float(np.mean(x)) for m, x in sorted(d.items())}
                for o, d in sorted(objs.items())
            }
            # every trial's counts, so two runs on the same trials can be paired afterwards
            # (scripts/compare_runs.py): None where the method did not run
            per_trial[det][group] = {
                "trial": [r.trial for r in rs],
                "object": [r.object_id for r in rs],
                **{
                    key: {
                        m: [
                            None
                            if m not in r.views
                            else int(fn(r.views[m].outcomes[det][: ev.top_n]))
                            for r in rs
                        ]
                        for m in methods
                    }
                    for key, fn in (("c1", lambda o: bool(o) and o[0]), ("c5", sum))
                },
            }
        views = [v for r in det_results for v in (*r.views.values(), *r.extra)]
        q = np.array([v.quality for v in views], dtype=np.float64)
        s = np.array([sum(v.outcomes[det]) / ev.top_n for v in views])
        keep = np.isfinite(q)
        q, s = q[keep], s[keep]
        ok = len(q) >= 3 and np.ptp(q) > 0 and np.ptp(s) > 0
        rho, p = spearman(q, s) if ok else (float("nan"), 1.0)
        corr[det] = {
            "rho": None if math.isnan(rho) else rho,
            "p": p,
            "n_views": len(q),
            "quality": params.scoring.quality,
        }
    out["ci"] = ci
    out["coverage"] = coverage
    out["per_object"] = per_object
    out["per_trial"] = per_trial
    out["per_trial_view"] = per_trial_views(results, methods_run(results))
    out["correlation"] = corr
    out["reasons"] = reasons
    out["clamps"] = {
        g: {
            "clamped": sum(r.clamped for r in results if r.group == g),
            "no_prediction": sum(not r.predicted for r in results if r.group == g),
            "trials": sum(r.group == g for r in results),
            "reasons": {
                k: sum(r.clamp_reason == k for r in results if r.group == g)
                for k in (*CLAMP_REASONS, "no_prediction")
            },
        }
        for g in GROUPS
    }
    out["label_error_m"] = label_errors(results)
    dec: dict[str, Any] = {"rounds": len(declutter)}
    for run in ("initial", "optimized"):
        tot: Counter = Counter()
        for d in declutter:
            tot.update(d[run])
        dec[run] = {
            **{k: int(tot[k]) for k in ("attempts", "successes", "objects", "removed")},
            "gsr": 100.0 * tot["successes"] / tot["attempts"] if tot["attempts"] else 0.0,
            "dr": 100.0 * tot["removed"] / tot["objects"] if tot["objects"] else 0.0,
        }
    out["declutter"] = dec
    timer_keys = sorted({k for r in results for k in r.timers})
    out["timing"] = {
        "trials": len(results),
        **{
            f"mean_{k}": float(np.mean([r.timers.get(k, 0.0) for r in results])) for k in timer_keys
        },
    }
    return out


def methods_run(results: Sequence[TrialResult]) -> list[str]:
    """Every method some trial ran, in the registry's order."""
    seen = {m for r in results for m in r.views}
    return [m for m in METHODS if m in seen] + sorted(seen - set(METHODS))


def _pose(x: np.ndarray) -> list[float]:
    """A (7,) pose as JSON, to 10 µm / 1e-5 of a quaternion component (deterministic)."""
    return [round(float(v), 5) for v in x]


def per_trial_views(results: Sequence[TrialResult], methods: Sequence[str]) -> dict[str, Any]:
    """Each trial's decision record, per group: the object's true pose at S0, every method's
    camera pose (world, [x, y, z, qw, qx, qy, qz]; None where it did not run), MVPNet's clamp
    reason (None when its prediction was admissible or no network ran; ``no_prediction`` when
    the view showed too little) and its relook position's distance to the Eq. 1 label; with a
    routed checkpoint, ``routed``: whether its wall network answered.  The
    trials are in ``per_trial``'s order, so a trial's outcomes can be set beside where each
    method looked (``scripts/view_gaps.py``)."""
    out: dict[str, Any] = {}
    for g in GROUPS:
        rs = [r for r in results if r.group == g]
        if not rs:
            continue
        out[g] = {
            "trial": [r.trial for r in rs],
            "object": [r.object_id for r in rs],
            "obj_pose": [_pose(r.obj_pose) for r in rs],
            "clamp": [r.clamp_reason for r in rs],
            "label_error_m": [
                None if r.label_error_m is None else round(r.label_error_m, 5) for r in rs
            ],
            "pose": {
                m: [_pose(r.views[m].cam_pose) if m in r.views else None for r in rs]
                for m in methods
            },
        }
        if any(r.routed is not None for r in rs):  # a routed checkpoint (docs/wall_policy.md)
            out[g]["routed"] = [r.routed for r in rs]
    return out


def label_errors(results: list) -> dict[str, Any]:
    """|MVPNet's relook position (after the clamp) − the Eq. 1 label position| (m) over the
    trials whose object has an optimum: the mean over all, and each group's mean, median and
    count (the similar objects' figure is the one to set beside the test split's error)."""

    def summary(errs: list[float]) -> dict[str, Any]:
        return {
            "mean": float(np.mean(errs)) if errs else None,
            "median": float(np.median(errs)) if errs else None,
            "n": len(errs),
        }

    errs = {g: [r.label_error_m for r in results if r.group == g and r.label_error_m is not None]
            for g in GROUPS}  # fmt: skip
    total = summary([e for g in GROUPS for e in errs[g]])
    return {"mean": total["mean"], "n": total["n"], "groups": {g: summary(errs[g]) for g in GROUPS}}


def finite(obj: Any) -> Any:
    """JSON-safe: NaN/inf -> None (write_json refuses NaN)."""
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
