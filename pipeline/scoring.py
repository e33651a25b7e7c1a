"""The score stage: every view of every object through the configured quality function.

Reads ``data/views/`` (``pipeline.dataset.schema``); writes ``data/scores/``, a Zarr v3 group
with one subgroup per object id holding

==============  ============  ===========================================================
``raw``         (K, R) f8     quality per view and repeat (R = ``scoring.repeats``)
``aggregate``   (K,) f8       mean over repeats: the view's score (paper §III-A-1)
``proxy``       (K,) f8       with ``scoring.refine``: each view's ``scoring.quality`` score
==============  ============  ===========================================================

Root attributes: ``object_ids``, ``quality``, ``repeats``, ``top_k``, ``seed`` (and ``refine``,
``refine_top`` when set).  Each view draws from ``pipeline.rng.view_rng(seed, object_id, k)``,
so the bytes do not depend on the worker count or the scheduling order; no timestamps are
stored.

``scoring.refine`` names a second, costlier quality (``physics``): ``scoring.quality`` scores
every view, then ``refine`` scores each object's ``scoring.refine_top`` best views by that score
(per rendered yaw), and ``raw`` / ``aggregate`` hold the refined scores, 0 for the views it did
not score.  A refined view draws from its own fresh ``view_rng``, the generator a whole run of
``scoring.quality: <refine>`` gives it, so it scores exactly what that run would
(docs/physics_labels.md, "Physics on the proxy's best views").
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from pipeline.config import ComputeConfig, Params, ScoringConfig
from pipeline.dataset.schema import VIEW_ARRAYS, VIEW_YAW
from pipeline.errors import MvpError
from pipeline.io import atomic_dir
from pipeline.parallel import map_items
from pipeline.quality import StoredView, check_scores, get_quality
from pipeline.rng import view_rng

SCORE_ARRAYS = ("raw", "aggregate")
PROXY = "proxy"  # with scoring.refine: the first quality's aggregate


def open_views(views_dir: Path | str) -> zarr.Group:
    views_dir = Path(views_dir)
    try:
        return zarr.open_group(str(views_dir), mode="r")
    except Exception as err:  # zarr raises several types for a missing/corrupt store
        raise MvpError(
            f"{views_dir}: not a readable Zarr views store ({type(err).__name__}); "
            "run `mvp render` first or pass --views"
        ) from None


def object_ids(views: zarr.Group) -> list[str]:
    return sorted(name for name, _ in views.groups())


def load_object(group: zarr.Group, where: str) -> dict[str, Any]:
    """All view arrays of one object group, validated (shapes, counts)."""
    missing = [a for a in VIEW_ARRAYS if a not in group]
    if missing:
        raise MvpError(f"{where}: arrays {missing} missing; re-run `mvp render`")
    data = {a: np.asarray(group[a][:]) for a in VIEW_ARRAYS}
    K = data["cam_pose"].shape[0]
    for a in VIEW_ARRAYS:
        if data[a].shape[0] != K:
            raise MvpError(f"{where}/{a}: {data[a].shape[0]} views, cam_pose has {K}")
    for pts, cnt in (("obj_points", "obj_count"), ("scene_points", "scene_count")):
        if np.any(data[cnt] < 0) or np.any(data[cnt] > data[pts].shape[1]):
            raise MvpError(f"{where}/{cnt}: counts outside [0, {data[pts].shape[1]}]")
    if not np.all(np.isfinite(data["cam_pose"])):
        raise MvpError(f"{where}/cam_pose: NaN/inf camera poses; re-run `mvp render`")
    data["attrs"] = dict(group.attrs)
    if VIEW_YAW in group:
        yaw = np.asarray(group[VIEW_YAW][:], dtype=np.float64)
        if yaw.shape != (K,) or not np.all(np.isfinite(yaw)):
            raise MvpError(f"{where}/{VIEW_YAW}: expected {K} finite yaws; re-run `mvp render`")
        data[VIEW_YAW] = yaw
    return data


def view_obj_poses(data: dict[str, Any], where: str) -> np.ndarray:
    """(K, 7) the object's world pose in each view of :func:`load_object`'s ``data``: the
    ``obj_pose`` attribute, turned by ``view_yaw`` when the views were rendered at several
    yaws (``render.yaws_deg``)."""
    from pipeline.geometry import yawed

    pose = np.asarray(data["attrs"].get("obj_pose", []), dtype=np.float64)
    if pose.shape != (7,):
        raise MvpError(f"{where}: attribute obj_pose must be 7 floats; re-run `mvp render`")
    K = data["cam_pose"].shape[0]
    yaws = data.get(VIEW_YAW, np.zeros(K))
    out = np.empty((K, 7))
    for y in np.unique(yaws):  # one pose per rendered yaw
        out[yaws == y] = yawed(pose, float(y))
    return out


def view_observation(
    data: dict[str, Any], object_id: str, k: int, mesh_root: Path | None
) -> StoredView:
    n, m = int(data["obj_count"][k]), int(data["scene_count"][k])
    attrs = data["attrs"]
    if VIEW_YAW in data:  # the object as it stood in this view
        from pipeline.geometry import yawed

        pose = yawed(np.asarray(attrs["obj_pose"], dtype=np.float64), float(data[VIEW_YAW][k]))
        attrs = {**attrs, "obj_pose": [float(v) for v in pose]}
    return StoredView(
        object_id=object_id,
        view=k,
        obj_points=data["obj_points"][k, :n].astype(np.float32),
        scene_points=data["scene_points"][k, :m].astype(np.float32),
        cam_pose=data["cam_pose"][k].astype(np.float64),
        attrs=attrs,
        mesh_root=mesh_root,
    )


def score_object(
    views_group_path: Path | str,
    cfg: ScoringConfig,
    seed: int,
    mesh_root: Path | str | None = None,
    params: Params | None = None,
) -> dict[str, np.ndarray]:
    """Score every view of one object group (``data/views/<object_id>``).

    ``params``: the run's, for the qualities that read more than ``scoring``
    (:data:`pipeline.quality.NEEDS_PARAMS`).  Returns ``raw`` (K, R) float64 and ``aggregate``
    (K,) float64, both in [0, 1]; with ``cfg.refine`` these are the refined scores and ``proxy``
    (K,) holds ``cfg.quality``'s aggregate.
    """
    path = Path(views_group_path)
    object_id = path.name
    try:
        group = zarr.open_group(str(path), mode="r")
    except Exception as err:
        raise MvpError(f"{path}: not a Zarr object group ({type(err).__name__})") from None
    data = load_object(group, str(path))
    root = Path(mesh_root) if mesh_root is not None else None
    K = data["cam_pose"].shape[0]
    raw = _score_views(data, object_id, range(K), cfg, seed, root, params, "scoring.quality")
    if cfg.refine is None:
        return {"raw": raw, "aggregate": raw.mean(axis=1)}
    proxy = raw.mean(axis=1)
    ref_cfg = cfg.model_copy(update={"quality": cfg.refine})
    refined = _score_views(
        data,
        object_id,
        refine_views(proxy, data.get(VIEW_YAW), cfg.refine_top),
        ref_cfg,
        seed,
        root,
        params,
        "scoring.refine",
    )
    return {"raw": refined, "aggregate": refined.mean(axis=1), PROXY: proxy}


def refine_views(proxy: np.ndarray, yaws: np.ndarray | None, top: int) -> list[int]:
    """The views ``scoring.refine`` scores: the ``top`` best by ``proxy`` among each rendered
    yaw's views (all views when ``yaws`` is None), ties to the lower index; ascending."""
    groups = (
        [np.arange(len(proxy))]
        if yaws is None
        else [np.flatnonzero(yaws == y) for y in np.unique(yaws)]
    )
    out: list[int] = []
    for idx in groups:
        out.extend(int(k) for k in idx[np.argsort(-proxy[idx], kind="stable")[:top]])
    return sorted(out)


def _score_views(
    data: dict[str, Any],
    object_id: str,
    views: Iterable[int],
    cfg: ScoringConfig,
    seed: int,
    root: Path | None,
    params: Params | None,
    field: str,
) -> np.ndarray:
    """(K, repeats) ``cfg.quality``'s scores of ``views`` (indices), 0 for the other views;
    ``field`` is the parameter that named the quality, for the errors."""
    quality = get_quality(cfg.quality, params, field)
    raw = np.zeros((data["cam_pose"].shape[0], cfg.repeats))
    for k in views:
        view = view_observation(data, object_id, k, root)
        raw[k] = check_scores(quality(view, view_rng(seed, object_id, k), cfg), view, cfg, field)
    return raw


def score_all(
    views_dir: Path | str,
    out_dir: Path | str,
    cfg: ScoringConfig,
    compute: ComputeConfig,
    seed: int,
    mesh_root: Path | str | None = None,
    progress: bool = True,
    params: Params | None = None,
) -> list[str]:
    """Score all objects of ``views_dir`` in parallel; write ``out_dir`` atomically.

    Returns the object ids written.  The quality name is resolved up front, so a typo (or a
    quality that needs ``params`` called without them) fails before any worker starts.
    """
    get_quality(cfg.quality, params)
    if cfg.refine is not None:
        get_quality(cfg.refine, params, "scoring.refine")
    views = open_views(views_dir)
    ids = object_ids(views)
    if not ids:
        raise MvpError(f"{views_dir}: holds no object groups; run `mvp render` first")
    fn = functools.partial(score_object, cfg=cfg, seed=seed, mesh_root=mesh_root, params=params)
    results = map_items(fn, [Path(views_dir) / i for i in ids], compute, "score", progress)
    with atomic_dir(out_dir) as tmp:
        root = zarr.open_group(str(tmp), mode="w")
        root.attrs.update(
            {
                "object_ids": ids,
                "quality": cfg.quality,
                "repeats": cfg.repeats,
                "top_k": cfg.top_k,
                "seed": seed,
            }
        )
        if cfg.refine is not None:
            root.attrs.update({"refine": cfg.refine, "refine_top": cfg.refine_top})
        for object_id, res in zip(ids, results, strict=True):
            g = root.create_group(object_id)
            for name in (n for n in (*SCORE_ARRAYS, PROXY) if n in res):
                arr = res[name]
                g.create_array(name, shape=arr.shape, dtype="f8", chunks=arr.shape)[...] = arr
    return ids


def read_scores(scores_dir: Path | str, object_id: str) -> dict[str, np.ndarray]:
    """``raw`` (K, R) and ``aggregate`` (K,) of one object from ``data/scores/``."""
    try:
        g = zarr.open_group(str(Path(scores_dir) / object_id), mode="r")
        return {name: np.asarray(g[name][:]) for name in SCORE_ARRAYS}
    except (KeyError, FileNotFoundError, ValueError) as err:
        raise MvpError(
            f"{scores_dir}/{object_id}: no scores ({type(err).__name__}); run `mvp score` first"
        ) from None
