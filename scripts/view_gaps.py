"""Where one relook loses to another: the paired SR-5 difference against how far apart they looked.

``mvp results`` writes each trial's decision record (``per_trial_view``: every method's camera
pose, the object's true pose, MVPNet's clamp reason). This script sets it beside the trial's
outcomes. For A's method and B's reference (default ``optimized`` against ``label``, the view
MVPNet is trained to predict) it bins the trials by the distance between the two camera
positions and prints, per bin, the trials, the paired SR-5 difference A − B with its 95 %
bootstrap interval, and the bin's part of the group's whole difference (its sum over all the
group's trials). The last column takes each trial's difference less its object's mean one: a
bin that still differs there differs within objects, not only in which objects fall in it.
Then the same split by A's clamp (MVPNet's prediction moved into the admissible region or
not); by direction: A's view more than 5° below B's, within 5°, more than 5° above, and more
than 10° nearer frontal in azimuth, within 10°, more than 10° further (world frame, about the
object's true centre); and each method's aim error: the angle between its optical axis and the
ray to the object's origin::

    python scripts/view_gaps.py metrics/results.json [--a optimized] [--b label] \\
        [--b-run OTHER.json] [--also NAME=RUN.json ...] [--detector antipodal] \\
        [--bins 0.05,0.1,0.2] [--json OUT.json] [--figure OUT.png]

``--b-run`` reads B's method from another run on the same trials (another model's, or a piece
with other methods), matched by trial index; the objects and the initial views' outcomes must
agree. ``--also NAME=RUN.json`` judges A's method of another run on the same trials (another
model's) against the same B, as one more table and one more series in the figure.

So a difference can be placed: in the trials where the network looked far from its label (a
wrong mode, another object's optimum), where it looked near it (then the distance is not what
costs), or where the clamp moved it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402
from pipeline.evaluation.world import GROUPS  # noqa: E402

ELEV_DEG = 5.0  # the direction split's elevation band: A within ±5° of B's elevation
FRONTAL_DEG = 10.0  # and its azimuth band: |azimuth| from frontal within ±10° of B's


def aim_error_deg(pose: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(N,) angle (deg) between each camera's optical axis (+z of its rotation) and the ray from
    it to ``target`` (N, 3)."""
    from pipeline.geometry import quat_to_matrix

    axis = quat_to_matrix(pose[:, 3:])[:, :, 2]
    ray = target - pose[:, :3]
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(axis * ray, axis=1), -1.0, 1.0)))


def _interval(
    d: np.ndarray, rng: np.random.Generator, n_boot: int
) -> tuple[float | None, float | None, float | None]:
    """Mean of the per-trial differences and its 95 % percentile bootstrap bounds (None for an
    empty bin: JSON has no NaN)."""
    if len(d) == 0:
        return None, None, None
    idx = rng.integers(0, len(d), size=(n_boot, len(d)))
    means = d[idx].mean(axis=1)
    return float(d.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def _record(run: dict, det: str, group: str, name: str) -> tuple[dict, dict]:
    if "per_trial_view" not in run:
        raise MvpError(
            f"{name} has no per_trial_view (each trial's camera poses): rerun it with this "
            "version's `mvp results`"
        )
    if group not in run["per_trial_view"] or group not in run["per_trial"].get(det, {}):
        raise MvpError(f"{name} has no {det}/{group} trials")
    views, counts = run["per_trial_view"][group], run["per_trial"][det][group]
    if views["trial"] != counts["trial"]:
        raise MvpError(f"{name}, {group}: per_trial_view and per_trial list different trials")
    return views, counts


def trial_table(
    run: dict, det: str, group: str, a: str, b: str, top_n: int, run_b: dict | None = None
) -> dict[str, Any]:
    """The paired trials of ``group``: per trial, the SR-5 difference A − B (points), the
    distance (m) between their camera positions, A's clamp and both aim errors (deg).  B's
    method is read from ``run_b`` when given (another run on the same trials: matched by trial
    index, refused unless the objects and the initial views' outcomes agree)."""
    va, ca = _record(run, det, group, "run A")
    vb, cb = (va, ca) if run_b is None else _record(run_b, det, group, "run B")
    for m, v, c in ((a, va, ca), (b, vb, cb)):
        if m not in v["pose"] or m not in c["c5"]:
            raise MvpError(f"method {m!r} did not run in this run (pick another with --a/--b)")
    at = {t: i for i, t in enumerate(vb["trial"])}
    pairs = [(i, at[t]) for i, t in enumerate(va["trial"]) if t in at]
    if run_b is not None:
        for i, k in pairs:
            same = va["object"][i] == vb["object"][k]
            if same and "initial" in ca["c5"] and "initial" in cb["c5"]:
                same = ca["c5"]["initial"][i] == cb["c5"]["initial"][k]
            if not same:
                raise MvpError(
                    f"{group} trial {va['trial'][i]}: the two runs disagree on its object or "
                    "initial outcomes, so they are not the same trials (same params and seed?)"
                )
    keep = [
        (i, k)
        for i, k in pairs
        if va["pose"][a][i] is not None
        and vb["pose"][b][k] is not None
        and ca["c5"][a][i] is not None
        and cb["c5"][b][k] is not None
    ]
    pa = np.array([va["pose"][a][i] for i, _ in keep], dtype=np.float64).reshape(-1, 7)
    pb = np.array([vb["pose"][b][k] for _, k in keep], dtype=np.float64).reshape(-1, 7)
    obj = np.array([va["obj_pose"][i] for i, _ in keep], dtype=np.float64).reshape(-1, 7)
    c5a = np.array([ca["c5"][a][i] for i, _ in keep], dtype=np.float64)
    c5b = np.array([cb["c5"][b][k] for _, k in keep], dtype=np.float64)
    clamp = [va["clamp"][i] for i, _ in keep]
    objects = np.array([va["object"][i] for i, _ in keep])
    diff = 100.0 * (c5a - c5b) / top_n
    within = diff.copy()  # each trial's difference less its object's mean difference
    for o in np.unique(objects):
        within[objects == o] -= diff[objects == o].mean()
    from pipeline.views import offset_to_spherical

    az_a, el_a, _ = offset_to_spherical(pa[:, :3] - obj[:, :3])
    az_b, el_b, _ = offset_to_spherical(pb[:, :3] - obj[:, :3])
    return {
        "trial": [va["trial"][i] for i, _ in keep],
        "diff": diff,
        "within": within,
        "gap_m": np.linalg.norm(pa[:, :3] - pb[:, :3], axis=1),
        # A's elevation above B's, and A's |azimuth| from frontal less B's (deg, world frame,
        # about the object's true centre): negative = A more frontal
        "d_elev_deg": np.degrees(el_a - el_b),
        "d_frontal_deg": np.degrees(np.abs(az_a) - np.abs(az_b)),
        "clamped": np.array([c not in (None, "no_prediction") for c in clamp], dtype=bool),
        "aim_a": aim_error_deg(pa, obj[:, :3]),
        "aim_b": aim_error_deg(pb, obj[:, :3]),
    }


def _row(
    t: dict[str, Any], sel: np.ndarray, label: str, rng: np.random.Generator, n_boot: int
) -> dict[str, Any]:
    """One bin of a group's trials ``t``: its trials, mean difference with its interval, its part
    of the group's mean difference (the bin's sum over every trial of the group), its median
    distance between the two views, and the mean difference within objects (each trial's less
    its object's mean: what the bin adds beyond which objects fall in it) with its interval."""
    d = t["diff"][sel]
    mean, low, high = _interval(d, rng, n_boot)
    w_mean, w_low, w_high = _interval(t["within"][sel], rng, n_boot)
    return {
        "bin": label,
        "trials": int(sel.sum()),
        "diff": mean,
        "low": low,
        "high": high,
        "part": float(d.sum() / len(t["diff"])),
        "median_gap_m": float(np.median(t["gap_m"][sel])) if sel.any() else None,
        "within": {"diff": w_mean, "low": w_low, "high": w_high},
    }


def gaps(
    run: dict,
    det: str,
    a: str,
    b: str,
    bins: list[float],
    top_n: int = 5,
    n_boot: int = 4000,
    seed: int = 0,
    run_b: dict | None = None,
) -> dict[str, Any]:
    """Per group: the whole difference and its split by the distance between the two views and
    by A's clamp (see the module doc); B's method from ``run_b`` when given."""
    if det not in run.get("per_trial", {}):
        raise MvpError(
            f"detector {det!r} did not run here (--detector: {sorted(run.get('per_trial', {}))})"
        )
    edges = [0.0, *bins, np.inf]
    out: dict[str, Any] = {}
    known = [g for g in GROUPS if g in run["per_trial"][det]]
    for group in known + sorted(set(run["per_trial"][det]) - set(known)):
        t = trial_table(run, det, group, a, b, top_n, run_b)
        rng = np.random.default_rng(seed)
        n = len(t["diff"])
        if n == 0:
            continue
        whole = _row(t, np.ones(n, dtype=bool), "all", rng, n_boot)
        by_gap = [
            _row(t, (t["gap_m"] >= lo) & (t["gap_m"] < hi), _bin_label(lo, hi), rng, n_boot)
            for lo, hi in zip(edges[:-1], edges[1:], strict=True)
        ]
        by_clamp = [
            _row(t, t["clamped"], f"{a} clamped", rng, n_boot),
            _row(t, ~t["clamped"], f"{a} admissible", rng, n_boot),
        ]
        de, df = t["d_elev_deg"], t["d_frontal_deg"]
        by_direction = [
            _row(t, de < -ELEV_DEG, f"{a} > {ELEV_DEG:g}° lower", rng, n_boot),
            _row(t, np.abs(de) <= ELEV_DEG, f"elevation within ±{ELEV_DEG:g}°", rng, n_boot),
            _row(t, de > ELEV_DEG, f"{a} > {ELEV_DEG:g}° higher", rng, n_boot),
            _row(t, df < -FRONTAL_DEG, f"{a} > {FRONTAL_DEG:g}° more frontal", rng, n_boot),
            _row(
                t,
                np.abs(df) <= FRONTAL_DEG,
                f"azimuth from frontal within ±{FRONTAL_DEG:g}°",
                rng,
                n_boot,
            ),
            _row(t, df > FRONTAL_DEG, f"{a} > {FRONTAL_DEG:g}° less frontal", rng, n_boot),
        ]
        out[group] = {
            "all": whole,
            "by_gap": by_gap,
            "by_clamp": by_clamp,
            "by_direction": by_direction,
            "mean_d_elev_deg": float(de.mean()),
            "mean_d_frontal_deg": float(df.mean()),
            "aim_deg": {
                a: {
                    "median": float(np.median(t["aim_a"])),
                    "p90": float(np.percentile(t["aim_a"], 90)),
                },
                b: {
                    "median": float(np.median(t["aim_b"])),
                    "p90": float(np.percentile(t["aim_b"], 90)),
                },
            },
        }
    return out


def _bin_label(lo: float, hi: float) -> str:
    cm = lambda x: f"{100 * x:g}"  # noqa: E731
    return f"≥ {cm(lo)} cm" if not np.isfinite(hi) else f"{cm(lo)}-{cm(hi)} cm"


def markdown(res: dict, a: str, b: str, det: str) -> str:
    lines = [f"{a} − {b}, SR-5 points per trial, paired ({det}; 95 % bootstrap CI)", ""]
    lines += [
        "| Group | Trials | Distance between the views | Δ [CI] | part of the whole "
        "| median distance | within objects [CI] |"
    ]
    lines += ["|---|---|---|---|---|---|---|"]
    for group, g in res.items():
        for r in [g["all"], *g["by_gap"], *g["by_clamp"], *g["by_direction"]]:
            gap = "—" if r["median_gap_m"] is None else f"{100 * r['median_gap_m']:.1f} cm"
            ci, w = (
                "—" if not r["trials"] else f"{x['diff']:+.1f} [{x['low']:+.1f}, {x['high']:+.1f}]"
                for x in (r, r["within"])
            )
            lines.append(
                f"| {group} | {r['trials']} | {r['bin']} | {ci} | {r['part']:+.2f} | {gap} | {w} |"
            )
    lines += [
        "",
        "Direction (deg, world frame, about the object's true centre; the last six rows split by "
        f"it, at ±{ELEV_DEG:g}° of elevation and ±{FRONTAL_DEG:g}° of azimuth from frontal). Aim "
        "error: the optical axis against the ray to the object's origin.",
        "",
    ]
    for group, g in res.items():
        lines.append(
            f"- {group}: {a} lies {g['mean_d_elev_deg']:+.1f}° above {b} and "
            f"{-g['mean_d_frontal_deg']:+.1f}° nearer frontal in azimuth, on average"
        )
    lines += ["", "Aim error, median / 90th percentile:", ""]
    for group, g in res.items():
        cells = ", ".join(
            f"{m} {v['median']:.1f} / {v['p90']:.1f}" for m, v in g["aim_deg"].items()
        )
        lines.append(f"- {group}: {cells}")
    return "\n".join(lines) + "\n"


def figure(series: dict[str, dict], a: str, b: str, path: Path) -> None:
    """The bins' differences with their intervals, one panel per group and one series per run
    (``series``: run name -> :func:`gaps`' result)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = list(next(iter(series.values())))
    fig, axes = plt.subplots(1, len(groups), figsize=(5.5 * len(groups), 3.8), squeeze=False)
    width = 0.6 / max(1, len(series))
    for ax, group in zip(axes[0], groups, strict=True):
        for k, (name, res) in enumerate(series.items()):
            rows = res[group]["by_gap"]
            x = np.arange(len(rows)) + (k - (len(series) - 1) / 2) * width
            keep = np.array([r["trials"] > 0 for r in rows])
            nan = float("nan")  # an empty bin's None
            d = np.array([nan if r["diff"] is None else r["diff"] for r in rows])
            lo, hi = (
                np.array([nan if r[bound] is None else r[bound] for r in rows])
                for bound in ("low", "high")
            )
            err = np.array([d - lo, hi - d])
            ax.errorbar(
                x[keep],
                d[keep],
                yerr=err[:, keep],
                fmt="o",
                capsize=3,
                label=f"{name}: {res[group]['all']['diff']:+.1f} overall",
            )
            for xi, r in zip(x[keep], [r for r in rows if r["trials"]], strict=True):
                ax.annotate(str(r["trials"]), (xi, r["high"]), fontsize=7, ha="center", va="bottom")
        first = next(iter(series.values()))[group]["by_gap"]
        ax.set_xticks(np.arange(len(first)), [r["bin"] for r in first], fontsize=8)
        ax.axhline(0.0, color="grey", lw=0.8)
        ax.set_title(f"{group}: {a} − {b}, SR-5 (trials per bin above)", fontsize=10)
        ax.set_xlabel("distance between the two views")
        ax.set_ylabel("SR-5 difference, points")
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="an `mvp results` metrics JSON with per_trial_view")
    ap.add_argument("--a", default="optimized", help="the method judged (default optimized)")
    ap.add_argument("--b", default="label", help="the reference (default label)")
    ap.add_argument(
        "--b-run",
        type=Path,
        default=None,
        help="read B's method from this run on the same trials (e.g. another model's)",
    )
    ap.add_argument(
        "--also",
        action="append",
        default=[],
        metavar="NAME=RUN.json",
        help="A's method from another run on the same trials too (another model), against the "
        "same B: one more table and series (repeatable)",
    )
    ap.add_argument("--name", default=None, help="RUN's name in the figure (default: its stem)")
    ap.add_argument("--detector", default="antipodal")
    ap.add_argument("--bins", default="0.05,0.1,0.2", help="distance bin edges, metres")
    ap.add_argument("--top-n", type=int, default=5)
    ap.add_argument("--bootstrap", type=int, default=4000)
    ap.add_argument("--json", type=Path, default=None, help="also write the table as JSON")
    ap.add_argument("--figure", type=Path, default=None, help="also draw the bins (PNG)")
    args = ap.parse_args()
    try:
        bins = [float(x) for x in args.bins.split(",") if x.strip()]
        if not bins or any(x <= 0 for x in bins) or bins != sorted(bins):
            raise ValueError
    except ValueError:
        sys.exit(
            f"--bins {args.bins!r}: give increasing positive distances in metres, e.g. 0.05,0.1"
        )
    also = []
    for item in args.also:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            sys.exit(f"--also {item!r}: give NAME=RUN.json, e.g. --also 11k=metrics/11k.json")
        also.append((name, Path(path)))
    series: dict[str, dict] = {}
    path = args.run
    try:
        run = json.loads(path.read_text())
        run_b = None if args.b_run is None else json.loads(args.b_run.read_text())
        series[args.name or args.run.stem] = gaps(
            run, args.detector, args.a, args.b, bins, args.top_n, args.bootstrap, run_b=run_b
        )
        for name, path in also:  # B from --b-run, else from RUN
            other = json.loads(path.read_text())
            series[name] = gaps(
                other, args.detector, args.a, args.b, bins, args.top_n, args.bootstrap,
                run_b=run if run_b is None else run_b,
            )  # fmt: skip
    except (OSError, json.JSONDecodeError, KeyError, MvpError) as e:
        sys.exit(f"{path}{'' if args.b_run is None else ' / ' + str(args.b_run)}: {e}")
    for k, (name, res) in enumerate(series.items()):
        print(
            ("\n" if k else "") + f"{name}: " + markdown(res, args.a, args.b, args.detector), end=""
        )
    if args.json:
        cmd = "python scripts/view_gaps.py " + " ".join(sys.argv[1:])
        out = {"command": cmd, "groups": series[next(iter(series))]}
        if also:
            out["also"] = {name: series[name] for name, _ in also}
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    if args.figure:
        figure(series, args.a, args.b, args.figure)


if __name__ == "__main__":
    main()
