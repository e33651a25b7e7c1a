"""Report and figures: Table I with every method, the deciding intervals, where the gain comes from.

:func:`report_markdown` renders the metrics dict (``pipeline.evaluation.aggregate``) as markdown;
:func:`write_figures` draws per-object SR-5 (initial / optimized / label / heuristic), the
predicted vs label positions in the object frame, and the clamps by reason; :func:`write_plots`
draws the first trials' initial vs optimized views.  :func:`write_outputs` writes everything
atomically (no partial output on error).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import Params
from pipeline.evaluation.aggregate import CONTRASTS, DECISIVE, SHARES
from pipeline.evaluation.declutter import DECLUTTER_OBJECTS
from pipeline.evaluation.relook import CLAMP_REASONS, METHODS
from pipeline.evaluation.trial import TrialResult
from pipeline.evaluation.world import GROUPS

LABELS = {
    "initial": "Initial",
    "optimized": "**Optimized (MVPNet)**",
    "optimized_aimed": "**Optimized, aimed (MVPNet Δt, look-at the estimated centre)**",
    "random": "Random relook",
    "heuristic": "Heuristic (frontal, high)",
    "oracle": "Oracle (quality search)",
    "label": "Label view (Eq. 1 optimum at the true pose)",
    "label_yaw": "Label view, yaw bins (optimum rendered nearest the true yaw)",
    "label_world": "Label view, world-fixed (canonical optimum's world offset, not turned)",
    "label_admissible": "Label view, admissible (best ranked canonical view admissible at the pose)",
    "label_nearest": "Label view, nearest admissible (ranked view admissible at the pose, nearest "
    "the optimum)",
    "world_mean": "World mean (training set's mean optimum offset)",
    "critic": "Critic (MVPNet's best-scored of evaluate.critic_views candidates)",
    "label_jitter10": "Label view moved 10 cm in a random direction (probe)",
    "label_jitter20": "Label view moved 20 cm in a random direction (probe)",
    "label_mean_half": "Halfway from the label view to the world mean (probe)",
}
FIGURE_METHODS = ("initial", "optimized", "label", "heuristic")
WIDE_CI_PTS = 4.5  # half-width above which the report says the intervals are too wide to decide
FIGURES = ("fig_per_object_sr5.png", "fig_positions_object_frame.png", "fig_clamps.png")


def _fmt(x: Any, nd: int = 1) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def _ci(d: dict | None) -> str:
    if d is None:
        return "–"
    return f"{d['diff']:+.1f} [{d['low']:+.1f}, {d['high']:+.1f}]"


def _bound(x: float | None) -> str:
    return "unbounded" if x is None else f"{x:.0f}"


def half_width(d: dict) -> float:
    return (d["high"] - d["low"]) / 2


def label_error_groups(le: dict) -> str:
    """Each group's median label error as a parenthesis, e.g. ' (similar 9.1, novel 24.0 cm
    median)', where the metrics hold them (those written before session 33 keep only the mean)."""
    groups = [(g, d) for g, d in le.get("groups", {}).items() if d["n"]]
    if not groups:
        return ""
    return " (" + ", ".join(f"{g} {100 * d['median']:.1f}" for g, d in groups) + " cm median)"


def report_markdown(metrics: dict, params: Params, title: str = "Evaluation") -> str:
    """The paper's Table I (+ baselines, intervals, correlation, declutter) as markdown."""
    ev = params.evaluate
    groups = [g for g in GROUPS if any(g in metrics[d] for d in ev.detectors)]
    methods = [
        m for m in METHODS if any(m in metrics[d].get(g, {}) for d in ev.detectors for g in groups)
    ]
    results_mode = bool(metrics["timing"].get("results_mode"))
    lines = [
        f"# {title} (paper Procedure 1, MuJoCo)",
        "",
        f"{ev.trials} paired trials per group (every method on the same scenes and S0), "
        f"top-{ev.top_n} grasps executed per view, seed {params.seed}, oracle of "
        f"{ev.oracle_views} views. SR in %; travel = camera distance from the initial view (m); "
        "decision = time to choose the view (s).",
        "",
    ]
    # a detector run as a second, smaller pass (results.cgn_trials) has its own timing entry
    passes = {k: v for k, v in metrics["timing"].items() if isinstance(v, dict)}
    for d, t in passes.items():
        pw = [
            half_width(metrics["ci"][d][g][m]["sr5"])
            for g in groups
            if g in metrics["ci"].get(d, {})
            for m in metrics["ci"][d][g]
            if m in METHODS
        ]
        lines += [
            f"`{d}` ran as a second pass: {t['trials']} trials in all, the first trials of each "
            f"group (the same scenes and camera poses), on {', '.join(t['methods'])} only"
            + (
                f"; its paired intervals against initial reach ±{max(pw):.1f} SR-5 points"
                if pw
                else ""
            )
            + f" ({t['wall_s'] / 60:.0f} min).",
            "",
        ]
    widths = [
        half_width(metrics["ci"][d][g][m]["sr5"])
        for d in ev.detectors
        if d not in passes
        for g in groups
        if g in metrics["ci"][d]
        for m in metrics["ci"][d][g]
        if m in METHODS
    ]
    if widths:
        w = max(widths)
        over = sum(x > WIDE_CI_PTS for x in widths)
        if results_mode:
            lines += [
                f"Paired 95 % intervals against initial: at most ±{w:.1f} SR-5 points "
                f"(target ±{WIDE_CI_PTS}: {over} of {len(widths)} wider).",
                "",
            ]
        elif w > WIDE_CI_PTS:
            lines += [
                f"**The intervals here are wide** (up to ±{w:.1f} SR-5 points at {ev.trials} "
                "trials per group): differences of a few points cannot be told from zero. "
                "`make results` runs the evaluation at power (`results.trials` per group) for the "
                "numbers that decide.",
                "",
            ]
        else:
            lines += [
                f"Paired 95 % intervals against initial are at most ±{w:.1f} SR-5 points.",
                "",
            ]
    cov = metrics.get("coverage", {})
    absent = [
        f"{m} in {cov[g].get(m, 0)}/{cov[g]['initial']} {g} trials"
        for g in groups
        for m in methods
        if g in cov and cov[g].get(m, 0) < cov[g]["initial"]
    ]
    if absent:
        lines += [
            "Methods absent where they do not apply (no Eq. 1 optimum for the object, or no "
            "training offset): " + ", ".join(absent) + "; their rows and intervals use only the "
            "trials where they apply.",
            "",
        ]
    lines += ["## Table I: SR-5 / SR-1 by detector and viewpoint", ""]
    head = (
        "| Detector | Viewpoint | "
        + " | ".join(f"{g.title()} SR-5 | {g.title()} SR-1" for g in groups)
        + " | travel (m) | decision (s) |"
    )
    lines += [head, "|" + "---|" * (head.count("|") - 1)]
    for det in ev.detectors:
        for m in methods:
            cells, tr, dc = [], [], []
            for g in groups:
                r = metrics[det].get(g, {}).get(m)
                cells += [_fmt(r and r["sr5"]), _fmt(r and r["sr1"])]
                if r:
                    tr.append(r["travel_m"])
                    dc.append(r["decision_s"])
            if not tr:
                continue  # the detector did not run on this method
            lines.append(
                f"| {det} | {LABELS[m]} | "
                + " | ".join(cells)
                + f" | {np.mean(tr):.3f} | {np.mean(dc):.3f} |"
            )
    lines += [
        "",
        "## Paired bootstrap: method − initial (percentage points, 95 % CI)",
        "",
        "| Detector | Group | Method | ΔSR-5 [CI] | ΔSR-1 [CI] |",
        "|---|---|---|---|---|",
    ]
    for det in ev.detectors:
        for g in groups:
            for m, d in metrics["ci"][det].get(g, {}).items():
                if m in METHODS:
                    lines.append(f"| {det} | {g} | {m} | {_ci(d['sr5'])} | {_ci(d['sr1'])} |")
    lines += [
        "",
        "## The comparisons that decide: optimized − each reference (paired, 95 % CI)",
        "",
        "| Detector | Group | Comparison | ΔSR-5 [CI] | ± | ΔSR-1 [CI] |",
        "|---|---|---|---|---|---|",
    ]
    for det in ev.detectors:
        for g in groups:
            for m in DECISIVE:
                d = metrics["ci"][det].get(g, {}).get(f"optimized-{m}")
                if d is not None:
                    lines.append(
                        f"| {det} | {g} | optimized − {m} | {_ci(d['sr5'])} | "
                        f"{half_width(d['sr5']):.1f} | {_ci(d['sr1'])} |"
                    )
    rows = [
        f"| {det} | {g} | {a} − {b} | {_ci(d['sr5'])} | {half_width(d['sr5']):.1f} | "
        f"{_ci(d['sr1'])} |"
        for det in ev.detectors
        for g in groups
        for a, b in CONTRASTS
        if (d := metrics["ci"][det].get(g, {}).get(f"{a}-{b}")) is not None
    ]
    if rows:
        lines += [
            "",
            "Designs paired on the same trials (`label_yaw`: the optimum rendered nearest "
            "the object's yaw; `label_world`: the canonical optimum's world offset, not turned "
            "with the object; `label`: Eq. 1's canonical optimum; docs/yaw_labels.md; "
            "`label_admissible`: the best ranked canonical view admissible at the pose, "
            "`label_nearest`: the one of them nearest Eq. 1's optimum, "
            "docs/admissible_labels.md; "
            "`critic`: the network's best-scored candidate against its own regressed view, "
            "docs/critic.md):",
            "",
            "| Detector | Group | Comparison | ΔSR-5 [CI] | ± | ΔSR-1 [CI] |",
            "|---|---|---|---|---|---|",
            *rows,
        ]
    lines += [
        "",
        "Share of a reference's SR-5 gain over initial that MVPNet realises "
        "(mean(optimized − initial) / mean(reference − initial), %, 95 % CI of the ratio over the "
        "same paired resamples; unbounded when the reference's gain is not clearly above zero):",
        "",
        "| Detector | Group | Reference | share [CI] | trials |",
        "|---|---|---|---|---|",
    ]
    for det in ev.detectors:
        for g in groups:
            for ref in SHARES:
                key = f"share_{ref}"
                if key not in metrics["ci"][det].get(g, {}):
                    continue
                s = metrics["ci"][det][g][key]
                cell = (
                    "– (no gain to share)"
                    if s is None
                    else f"{s['share']:.0f} [{_bound(s['low'])}, {_bound(s['high'])}]"
                )
                lines.append(
                    f"| {det} | {g} | {ref} | {cell} | {'' if s is None else s['trials']} |"
                )
    if not results_mode:
        lines += [
            "",
            f"## View quality (`{params.scoring.quality}`) vs physical SR-5",
            "",
            "| Detector | Spearman ρ | p | views |",
            "|---|---|---|---|",
        ]
        for det, c in metrics["correlation"].items():
            lines.append(f"| {det} | {_fmt(c['rho'], 3)} | {c['p']:.2g} | {c['n_views']} |")
    cl = metrics["clamps"]
    lines += [
        "",
        "Optimized views clamped into the admissible region: "
        + ", ".join(
            f"{g} {cl[g]['clamped']}/{cl[g]['trials']} (no prediction: {cl[g]['no_prediction']})"
            for g in groups
        )
        + ".",
    ]
    le = metrics["label_error_m"]
    if le["n"]:
        lines.append(
            f"Mean distance of the predicted position from the Eq. 1 optimum: "
            f"{100 * le['mean']:.1f} cm over {le['n']} trials{label_error_groups(le)}."
        )
    lines += figure_notes(metrics, params, groups)
    dec = metrics["declutter"]
    if dec["rounds"]:
        lines += [
            "",
            f"## Table VIII: decluttering ({dec['rounds']} rounds of {DECLUTTER_OBJECTS} "
            f"objects, detector {ev.detectors[0]})",
            "",
            "| Viewpoint | GSR (%) | DR (%) | attempts | removed |",
            "|---|---|---|---|---|",
        ]
        for run in ("initial", "optimized"):
            d = dec[run]
            lines.append(
                f"| {LABELS[run]} | {_fmt(d['gsr'])} | {_fmt(d['dr'])} | {d['attempts']} "
                f"| {d['removed']}/{d['objects']} |"
            )
    t = metrics["timing"]
    lines += [
        "",
        "## Cost",
        "",
        f"{t['trials']} trials + {dec['rounds']} declutter rounds in {t.get('wall_s', 0):.1f} s "
        "wall on "
        f"{t.get('workers', 1)} worker(s): {t.get('mean_trial_s', 0):.2f} s per trial "
        f"(render {t.get('mean_render_s', 0):.2f} s for {t.get('mean_renders', 0):.1f} renders, "
        f"quality {t.get('mean_quality_s', 0):.2f} s for {t.get('mean_quality_views', 0):.1f} "
        f"views, detect {t.get('mean_detect_s', 0):.2f}, physics {t.get('mean_physics_s', 0):.2f} s"
        f" for {t.get('mean_grasps', 0):.0f} grasps).",
        "",
    ]
    return "\n".join(lines)


def figure_notes(metrics: dict, params: Params, groups: list[str]) -> list[str]:
    """'What the figures say', computed from the metrics (no canned conclusions)."""
    det = params.evaluate.detectors[0]
    out = ["", f"## What the figures say ({det})", ""]
    for g in groups:
        po = metrics["per_object"][det].get(g, {})
        gains = {o: d["optimized"] - d["initial"] for o, d in po.items() if "optimized" in d}
        if not gains:
            continue
        up = sum(v > 0 for v in gains.values())
        down = sum(v < 0 for v in gains.values())
        best = max(gains, key=gains.get)
        worst = min(gains, key=gains.get)
        lab = [d["label"] - d["initial"] for d in po.values() if "label" in d]
        if lab:
            tail = f"; the label view raises it on {sum(x > 0 for x in lab)} of {len(lab)}."
        elif "label" in metrics["timing"].get("methods", METHODS):
            tail = "; no label view (no optima for these objects)."
        else:
            tail = "; the `label` method was not run."
        out.append(
            f"- {g}: MVPNet raises SR-5 on {up} of {len(gains)} objects and lowers it on {down} "
            f"(best {best} {gains[best]:+.0f}, worst {worst} {gains[worst]:+.0f} points)" + tail
        )
    cl = metrics["clamps"]
    for g in groups:
        rs = {k: v for k, v in cl[g]["reasons"].items() if v}
        if rs:
            out.append(
                f"- {g} clamps by reason: " + ", ".join(f"{k} {v}" for k, v in rs.items()) + "."
            )
    le = metrics["label_error_m"]
    if le["n"]:
        out.append(
            f"- predicted positions lie {100 * le['mean']:.1f} cm from the label positions on "
            f"average{label_error_groups(le)}; fig_positions_object_frame.png draws them in "
            "the object frame, a line joining each prediction to its label."
        )
    return out


def _draw_grasp(ax, pose: np.ndarray, width: float, K, colour: str) -> None:
    """Project the hand's boxes (gripper.hand_boxes at ``width``, camera frame) as outlines."""
    from pipeline.grasps import gripper
    from pipeline.sim.camera import project

    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    for box in gripper.hand_boxes(width):
        corners = np.asarray(box.center) + signs * np.asarray(box.half)  # (8, 3) grasp frame
        cam = corners @ pose[:3, :3].T + pose[:3, 3]
        if np.any(cam[:, 2] <= 0.01):
            continue
        uv, _ = project(cam, K)
        for a, b in edges:
            ax.plot(uv[[a, b], 0], uv[[a, b], 1], color=colour, lw=1.0)


def write_plots(results: Sequence[TrialResult], params: Params, out_dir: Path) -> list[str]:
    """PNG per plotted trial: initial vs optimized depth, target mask, best grasp outline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.sim.camera import Intrinsics

    K = Intrinsics.from_config(params.camera)
    written = []
    for r in results:
        if r.plot is None:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.0))
        for ax, name in zip(axes, ("initial", "optimized"), strict=True):
            p = r.plot[name]
            d = np.where(p["mask"] | (p["depth"] < params.camera.far_m * 0.999), p["depth"], np.nan)
            ax.imshow(d, cmap="gray_r")
            ax.imshow(np.ma.masked_where(~p["mask"], p["mask"]), cmap="autumn", alpha=0.45)
            if p["best"] is not None:
                ok = bool(p["outcomes"] and p["outcomes"][0])
                _draw_grasp(ax, p["best"][0], p["best"][1], K, "lime" if ok else "red")
            ax.set_xlim(0, K.width)
            ax.set_ylim(K.height, 0)
            ax.set_title(
                f"{name}: {sum(p['outcomes'])}/{params.evaluate.top_n} ({r.plot['detector']})",
                fontsize=9,
            )
            ax.axis("off")
        fig.suptitle(f"{r.group} trial {r.trial}, object {r.object_id}", fontsize=9)
        fig.tight_layout()
        name = f"{r.group}_{r.trial:03d}.png"
        fig.savefig(out_dir / name, dpi=100)
        plt.close(fig)
        written.append(name)
    return written


def write_figures(
    metrics: dict, results: Sequence[TrialResult], params: Params, out: Path
) -> list[str]:
    """The three 'where the gain comes from' figures (:data:`FIGURES`) into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    det = params.evaluate.detectors[0]
    groups = [g for g in GROUPS if g in metrics["per_object"][det]]
    colours = {
        "initial": "0.6",
        "optimized": "tab:blue",
        "label": "tab:green",
        "heuristic": "tab:orange",
    }

    fig, axes = plt.subplots(len(groups), 1, figsize=(10, 2.8 * len(groups)), squeeze=False)
    for ax, g in zip(axes[:, 0], groups, strict=True):
        po = metrics["per_object"][det][g]
        objs = sorted(po, key=lambda o: po[o].get("initial", 0.0))
        x = np.arange(len(objs))
        w = 0.8 / len(FIGURE_METHODS)
        for i, m in enumerate(FIGURE_METHODS):
            y = [po[o].get(m, np.nan) for o in objs]
            ax.bar(x + (i - 1.5) * w, y, w, label=m, color=colours[m])
        ax.set_xticks(x, [o[:6] for o in objs], rotation=90, fontsize=6)
        ax.set_ylabel("SR-5 (%)")
        ax.set_ylim(0, 100)
        ax.set_title(f"{g}: per object ({det}), sorted by initial SR-5", fontsize=9)
        ax.legend(fontsize=7, ncol=4, loc="upper left")
    fig.tight_layout()
    fig.savefig(out / FIGURES[0], dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for g, mk in zip(GROUPS, ("o", "^"), strict=True):
        rs = [r for r in results if r.group == g and r.pred_obj is not None]
        if not rs:
            continue
        pred = np.stack([r.pred_obj for r in rs])
        for ax, (a, b, na, nb) in zip(axes, ((0, 1, "x", "y"), (0, 2, "x", "z")), strict=True):
            ax.scatter(
                pred[:, a], pred[:, b], s=8, marker=mk, color="tab:blue", label=f"predicted ({g})"
            )
            lab = [(r.pred_obj, r.label_obj) for r in rs if r.label_obj is not None]
            if lab:
                L = np.stack([lb for _, lb in lab])
                ax.scatter(
                    L[:, a], L[:, b], s=14, marker=mk, color="tab:green", label=f"label ({g})"
                )
                for p, lb in lab:
                    ax.plot([p[a], lb[a]], [p[b], lb[b]], color="0.8", lw=0.5, zorder=0)
            ax.set_xlabel(f"{na} (m, object frame)")
            ax.set_ylabel(f"{nb} (m, object frame)")
            ax.set_aspect("equal", adjustable="datalim")
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=7)
    fig.suptitle("MVPNet's raw predicted camera positions vs the Eq. 1 labels", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / FIGURES[1], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3))
    keys = (*CLAMP_REASONS, "no_prediction")
    x = np.arange(len(keys))
    for i, g in enumerate(groups):
        c = metrics["clamps"][g]
        ax.bar(
            x + (i - 0.5) * 0.4,
            [c["reasons"][k] for k in keys],
            0.4,
            label=f"{g} ({c['clamped']}/{c['trials']} clamped)",
        )
    ax.set_xticks(x, keys, fontsize=7)
    ax.set_ylabel("optimized trials")
    ax.set_title("Why MVPNet's predicted view was moved into the admissible region", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / FIGURES[2], dpi=100)
    plt.close(fig)
    return list(FIGURES)


def write_outputs(
    metrics: dict,
    results: Sequence[TrialResult],
    params: Params,
    metrics_path: Path,
    report_path: Path,
    plots_dir: Path,
    title: str = "Evaluation",
) -> None:
    """Write the metrics JSON, the markdown report and the plots folder, each atomically."""
    from pipeline.io import atomic_dir, atomic_file, write_json

    report = report_markdown(metrics, params, title)  # fails before anything is written
    with atomic_dir(plots_dir) as tmp:
        write_plots(results, params, tmp)
        write_figures(metrics, results, params, tmp)
    with atomic_file(report_path) as tmp:
        tmp.write_text(report)
    write_json(metrics_path, metrics)
