"""The optimum stage (paper §III-A-1, Eq. 1): DBSCAN over the best views, per object.

The ``optimum.top_m`` best-scoring views (paper 800) give camera positions in the object frame,
``p = R_objᵀ (t_cam - t_obj)``; DBSCAN (eps = ``optimum.eps_scale`` x the median distance to the
4th nearest neighbour among them, ``optimum.min_samples``) clusters them and the centroid of the
largest cluster is the object's optimal viewpoint ``p_cam^obj`` (ties: higher summed score, then
lower label).  Per object the result is one of

* ``ok``        centroid of the largest cluster;
* ``fallback``  DBSCAN found no cluster: the best single view's position, with ``reason``;
* ``failed``    no usable scores (object never visible, all scores zero, NaN): ``position`` is
                null and ``reason`` says why.  Downstream stages must skip these objects.

Every record also keeps its ``optimum.ranked`` best-scoring views (``ranked``: view indices,
object-frame positions and scores, best first), the candidates of ``samples.label:
eq1_admissible`` and ``eq1_nearest`` (docs/admissible_labels.md).

``data/optima.json`` maps object id -> that record; ``plots/views/<object_id>.png`` shows the
paper's Fig. 4 (3D scatter of view positions coloured by score plus the X-Y, X-Z, Y-Z
projections, the optimum starred).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import ComputeConfig, OptimumConfig
from pipeline.errors import MvpError
from pipeline.geometry import quat_to_matrix
from pipeline.io import atomic_dir, write_json

NEIGHBOURS = 4  # eps scale: median distance to the 4th nearest neighbour


def positions_in_object(cam_pose: np.ndarray, obj_pose: np.ndarray) -> np.ndarray:
    """cam_pose (K, 7), obj_pose (7,) world poses -> (K, 3) camera positions, object frame (m)."""
    R = quat_to_matrix(np.asarray(obj_pose[3:], dtype=np.float64))
    return (np.asarray(cam_pose[:, :3], dtype=np.float64) - obj_pose[:3]) @ R


def _stats(scores: np.ndarray) -> dict[str, float]:
    return {
        "max": float(scores.max()),
        "median": float(np.median(scores)),
        "mean": float(scores.mean()),
        "min": float(scores.min()),
    }


def find_optimum(
    positions: np.ndarray, scores: np.ndarray, visible: np.ndarray, cfg: OptimumConfig
) -> dict[str, Any]:
    """One object's optimum.

    positions: (K, 3) camera positions in the object frame, metres; scores: (K,) view scores;
    visible: (K,) bool, the object was seen in the view.  Returns the JSON-ready record
    (``status``, ``position`` or null, ``reason``, ``cluster_size``, ``top_m``, ``eps_m``,
    ``best_view``, ``score`` stats, ``cluster_views``).
    """
    from sklearn.cluster import DBSCAN

    positions = np.asarray(positions, dtype=np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    rec: dict[str, Any] = {
        "status": "failed",
        "position": None,
        "reason": None,
        "cluster_size": 0,
        "top_m": 0,
        "eps_m": None,
        "best_view": None,
        "score": None,
        "cluster_views": [],
        "ranked": {"views": [], "positions": [], "scores": []},
    }
    if positions.shape != (len(scores), 3) or len(scores) == 0:
        rec["reason"] = (
            f"expected (K, 3) positions for K={len(scores)} scores, got {positions.shape}"
        )
        return rec
    bad = ~np.isfinite(scores) | ~np.all(np.isfinite(positions), axis=1)
    if bad.any():
        rec["reason"] = f"{int(bad.sum())} of {len(scores)} views have NaN/inf scores or poses"
        return rec
    rec["score"] = _stats(scores)
    if not np.any(visible):
        rec["reason"] = "the object is never visible in any view"
        return rec
    if not np.any(scores > 0):
        rec["reason"] = "all view scores are zero: no view affords a grasp"
        return rec
    order = np.argsort(-scores, kind="stable")
    order = order[scores[order] > 0]
    # samples.label: eq1_admissible's and eq1_nearest's candidates, best first
    ranked = order[: cfg.ranked]
    rec["ranked"] = {
        "views": [int(k) for k in ranked],
        "positions": positions[ranked].tolist(),
        "scores": scores[ranked].tolist(),
    }
    order = order[: cfg.top_m]
    best = int(order[0])
    rec.update(best_view=best, top_m=int(len(order)))
    top = positions[order]
    if len(order) > NEIGHBOURS:
        d = np.linalg.norm(top[:, None] - top[None], axis=-1)
        kth = np.sort(d, axis=1)[:, NEIGHBOURS]
        eps = float(cfg.eps_scale * np.median(kth))
    else:
        eps = 0.0
    rec["eps_m"] = eps
    labels = np.full(len(order), -1)
    if eps > 0 and len(order) >= cfg.min_samples:
        labels = DBSCAN(eps=eps, min_samples=cfg.min_samples).fit(top).labels_
    clusters = sorted(set(labels.tolist()) - {-1})
    if not clusters:
        if len(order) <= NEIGHBOURS:
            # optimum.top_m <= 4 is how a user asks for the best view itself (docs/results.md,
            # "Best-view labels"); a few positive views of a poorly seen object end here too
            why = (
                f"only {len(order)} best views (optimum.top_m={cfg.top_m}), too few to set "
                f"DBSCAN's eps (from the {NEIGHBOURS}th-nearest-neighbour distance)"
            )
        else:
            why = (
                f"DBSCAN found no cluster among the {len(order)} best views (eps="
                f"{eps:.4f} m, min_samples={cfg.min_samples})"
            )
        rec.update(
            status="fallback",
            position=positions[best].tolist(),
            reason=f"{why}: best single view used",
            cluster_size=1,
            cluster_views=[best],
        )
        return rec
    key = [
        (int(np.sum(labels == c)), float(scores[order][labels == c].sum()), -c) for c in clusters
    ]
    chosen = clusters[max(range(len(clusters)), key=lambda i: key[i])]
    members = labels == chosen
    rec.update(
        status="ok",
        position=top[members].mean(axis=0).tolist(),
        cluster_size=int(members.sum()),
        cluster_views=sorted(int(k) for k in order[members]),
    )
    return rec


def bin_optimum(
    cam_pose: np.ndarray,
    obj_poses: np.ndarray,
    scores: np.ndarray,
    visible: np.ndarray,
    idx: np.ndarray,
    yaw_deg: float,
    cfg: OptimumConfig,
) -> dict[str, Any]:
    """One yaw bin's record: :func:`find_optimum` over the views ``idx`` (one object pose), its
    view indices mapped back to the object's full view list, and the bin's ``yaw_deg``.

    cam_pose, obj_poses: (K, 7) world poses per view; scores, visible: (K,)."""
    pose = obj_poses[idx[0]]
    b = find_optimum(positions_in_object(cam_pose[idx], pose), scores[idx], visible[idx], cfg)
    if b["best_view"] is not None:
        b["best_view"] = int(idx[b["best_view"]])
    b["cluster_views"] = [int(idx[k]) for k in b["cluster_views"]]
    b["ranked"]["views"] = [int(idx[k]) for k in b["ranked"]["views"]]
    return {"yaw_deg": yaw_deg, **b}


def with_yaw_bins(bins: list[dict[str, Any]], top: int) -> dict[str, Any]:
    """An object's optima.json record: bin ``top``'s fields at the top level, every bin under
    ``yaw_bins``."""
    return {**{k: v for k, v in bins[top].items() if k != "yaw_deg"}, "yaw_bins": bins}


def _figure_task(args: tuple) -> bytes:
    """One dask task of :func:`run_optimum`: a figure's PNG bytes, which the stage's own
    process writes (a worker on another machine cannot reach its folder)."""
    return figure_png(*args)


def figure_png(
    object_id: str, positions: np.ndarray, scores: np.ndarray, rec: dict[str, Any]
) -> bytes:
    """Paper Fig. 4 for one object as PNG bytes: 3D scatter + three projections, optimum
    starred.  The same bytes in any process (no timestamp or software metadata)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(10, 8), dpi=80)
    opt = np.asarray(rec["position"]) if rec["position"] is not None else None
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    sc = ax.scatter(
        *positions.T, c=scores, cmap="viridis", s=12, vmin=0, vmax=max(scores.max(), 1e-9)
    )
    if opt is not None:
        ax.scatter(*opt, marker="*", s=250, c="red")
    ax.set_xlabel("x (m)"), ax.set_ylabel("y (m)"), ax.set_zlabel("z (m)")
    for i, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
        ax2 = fig.add_subplot(2, 2, i + 2)
        ax2.scatter(
            positions[:, a],
            positions[:, b],
            c=scores,
            cmap="viridis",
            s=12,
            vmin=0,
            vmax=max(scores.max(), 1e-9),
        )
        if opt is not None:
            ax2.scatter(opt[a], opt[b], marker="*", s=250, c="red")
        ax2.set_xlabel(f"{'xyz'[a]} (m)"), ax2.set_ylabel(f"{'xyz'[b]} (m)")
        ax2.set_aspect("equal", adjustable="datalim")
    fig.colorbar(sc, ax=fig.axes, shrink=0.6, label="view score")
    fig.suptitle(f"{object_id}: {rec['status']} (cluster {rec['cluster_size']}/{rec['top_m']})")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def run_optimum(
    views_dir: Path | str,
    scores_dir: Path | str,
    optima_path: Path | str,
    plots_dir: Path | str | None,
    cfg: OptimumConfig,
    compute: ComputeConfig | None = None,
) -> dict[str, dict[str, Any]]:
    """Optimum of every object in ``scores_dir``; writes ``optima_path`` and the figures.

    The clustering takes a few seconds in this process; the figures (0.55 s each, ~45 s for
    the default's 83 objects on one core) are drawn on ``compute``'s workers (None: here)."""
    from pipeline.dataset.schema import VIEW_YAW
    from pipeline.scoring import load_object, object_ids, open_views, read_scores, view_obj_poses

    views = open_views(views_dir)
    ids = object_ids(views)
    if not ids:
        raise MvpError(f"{views_dir}: holds no object groups; run `mvp render` first")
    results: dict[str, dict[str, Any]] = {}
    plot_data = []
    for object_id in ids:
        where = f"{views_dir}/{object_id}"
        data = load_object(views[object_id], where)
        agg = read_scores(scores_dir, object_id)["aggregate"]
        if agg.shape != (data["cam_pose"].shape[0],):
            raise MvpError(
                f"{scores_dir}/{object_id}: {agg.shape[0]} scores for "
                f"{data['cam_pose'].shape[0]} views; re-run `mvp score`"
            )
        obj_poses = view_obj_poses(data, where)
        visible = data["obj_count"] > 0
        yaws = data.get(VIEW_YAW)
        canon = np.ones(len(agg), bool) if yaws is None else yaws == yaws[0]
        pos = positions_in_object(data["cam_pose"][canon], obj_poses[canon][0])
        if yaws is None:
            rec = find_optimum(pos, agg, visible, cfg)
        else:
            bins = [
                bin_optimum(
                    data["cam_pose"],
                    obj_poses,
                    agg,
                    visible,
                    np.flatnonzero(yaws == y),
                    round(float(np.degrees(y)), 9),
                    cfg,
                )
                for y in np.unique(yaws)
            ]
            # the top-level record (Eq. 1's p_cam^obj) is the canonical bin: the yaw stored
            # first (pipeline.render.yaw_order, the one nearest 0)
            rec = with_yaw_bins(bins, int(np.searchsorted(np.unique(yaws), yaws[0])))
        results[object_id] = rec
        plot_data.append((object_id, pos, agg[canon], rec))
    pngs: list[bytes] = []
    if plots_dir is not None:  # drawn before anything is written: a failed figure leaves no output
        from pipeline.parallel import map_items

        tasks = [(oid, pos, np.nan_to_num(agg), rec) for oid, pos, agg, rec in plot_data]
        compute = compute or ComputeConfig(scheduler="synchronous")
        pngs = map_items(_figure_task, tasks, compute, desc="optimum figures")
    write_json(optima_path, results)
    if plots_dir is not None:
        with atomic_dir(plots_dir) as tmp:
            for (object_id, *_), png in zip(plot_data, pngs, strict=True):
                (tmp / f"{object_id}.png").write_bytes(png)
    return results
