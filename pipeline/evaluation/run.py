"""Entry points: validate inputs into a :class:`Job`, run every trial (and declutter round).

:func:`evaluate` is the ``evaluate`` stage (``evaluate.*``: trials, oracle views, decluttering,
the quality/SR-5 correlation); :func:`results_params` turns it into ``mvp results`` (the
evaluation at power: ``results.*`` trials, a cheaper oracle, no decluttering and no quality
scoring of the methods' views, which only the correlation reads).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import ComputeConfig, Params
from pipeline.errors import MvpError
from pipeline.evaluation import declutter as D
from pipeline.evaluation import trial as T
from pipeline.evaluation.aggregate import aggregate, finite
from pipeline.evaluation.relook import METHODS, RESULTS_METHODS
from pipeline.evaluation.world import GROUPS, Job, _catalog, resolve_detectors


def world_mean_offset(samples: Path | str) -> tuple[float, float, float]:
    """(3,) mean over the training split of ``data/samples.zarr`` of R(q_obj) p_cam^obj: the
    Eq. 1 optimum's world-frame offset from the object centre (metres)."""
    import zarr

    from pipeline.geometry import quat_to_matrix

    path = Path(samples)
    if not path.is_dir():
        raise MvpError(f"--samples {path}: no such samples store; run `dvc repro samples` first")
    try:
        g = zarr.open_group(str(path), mode="r")["train"]
        poses, p_obj = np.asarray(g["obj_pose"][:]), np.asarray(g["p_cam_obj"][:])
    except (KeyError, FileNotFoundError, ValueError) as err:
        raise MvpError(
            f"--samples {path}: not a samples store with train/obj_pose and train/p_cam_obj "
            f"({err}); rerun `dvc repro samples`"
        ) from None
    if len(poses) == 0 or poses.shape != (len(p_obj), 7) or p_obj.shape[1:] != (3,):
        raise MvpError(f"--samples {path}: the train split is empty or malformed; rerun samples")
    off = np.stack([quat_to_matrix(q[3:]) @ p for q, p in zip(poses, p_obj, strict=True)])
    m = off.mean(axis=0)
    return float(m[0]), float(m[1]), float(m[2])


def eval_catalog(params: Params, repo_root: Path | str = ".") -> tuple:
    """The catalog the trials draw from: the configured one, or, with
    ``evaluate.novel_mesh_dir``, its similar objects + that folder's meshes as the novel group."""
    from pipeline.sim.catalog import folder_catalog

    cat = _catalog(params.objects.model_dump_json(), str(repo_root))
    folder = params.evaluate.novel_mesh_dir
    if folder is None:
        return cat
    novel = folder_catalog(folder, params.objects, "novel", "evaluate.novel_mesh_dir", repo_root)
    return (*(o for o in cat if o.group == "similar"), *novel)


def prepare_job(
    params: Params,
    checkpoint: Path | str,
    optima: Mapping[str, Any],
    repo_root: Path | str = ".",
    world_offset: tuple[float, float, float] | None = None,
    results_mode: bool = False,
    methods: tuple[str, ...] | None = None,
) -> Job:
    """Validate inputs before any trial runs: checkpoint vs model config, detectors, groups,
    the novel mesh folder."""
    from pipeline.inference import load_model

    # MvpError: missing, foreign or other model config; a check only, so not traced (3 s)
    load_model(checkpoint, params.model, trace=False)
    resolve_detectors(params.evaluate.detectors)
    source = "methods"
    if methods is None and not results_mode:  # the stage's own list; `mvp results` runs all
        methods, source = params.evaluate.methods, "evaluate.methods"
    if methods is not None:
        bad = [m for m in methods if m not in METHODS]
        if bad or not methods or methods[0] != "initial":
            unknown = f" ({bad} not registered)" if bad else ""
            raise MvpError(
                f"{source} {list(methods)}{unknown}: list 'initial' first, then relooks from "
                f"{list(METHODS)}"
            )
        twice = sorted({m for m in methods if methods.count(m) > 1})
        if twice:  # evaluate.methods is checked when params load; `mvp results --methods` here
            raise MvpError(f"{source} {list(methods)}: {twice} listed twice; name each once")
    cat = eval_catalog(params, repo_root)
    groups = {g: tuple(i for i, o in enumerate(cat) if o.group == g) for g in GROUPS}
    groups = {g: v for g, v in groups.items() if v}
    if not groups:
        raise MvpError("objects: the catalog is empty; check objects.mesh_dir")
    n_views = (
        len(RESULTS_METHODS if methods is None else methods) * params.evaluate.trials * len(groups)
    )
    extra = max(
        0,
        math.ceil(
            (params.evaluate.correlation_views - n_views) / (params.evaluate.trials * len(groups))
        ),
    )
    if results_mode:
        extra = 0
    return Job(
        params,
        str(checkpoint),
        str(repo_root),
        dict(optima),
        groups,
        extra,
        cat,
        world_offset,
        results_mode,
        methods,
    )


def results_params(params: Params) -> Params:
    """``params`` with ``results.*`` applied to ``evaluate`` and decluttering off."""
    r = params.results
    ev = params.evaluate.model_copy(
        update={
            "trials": r.trials,
            "oracle_views": r.oracle_views,
            "bootstrap": r.bootstrap,
            "declutter_rounds": 0,
        }
    )
    return params.model_copy(update={"evaluate": ev})


def _task(job: Job, args: tuple) -> Any:
    """One dask task: a trial ("trial", group, i) or a declutter round ("declutter", k) of
    ``job`` (map_items' ``shared``: sent to each worker once).  Both kinds go through one
    map_items call, so the workers (and their caches) start once."""
    if args[0] == "trial":
        _, group, i = args
        return T.run_trial(job, group, i)
    _, k = args
    return D.run_declutter(job, k)


def evaluate(
    params: Params,
    checkpoint: Path | str,
    optima: Mapping[str, Any],
    compute: ComputeConfig,
    repo_root: Path | str = ".",
    world_offset: tuple[float, float, float] | None = None,
    results_mode: bool = False,
    methods: tuple[str, ...] | None = None,
    first_trial: int = 0,
) -> tuple[dict, list]:
    """Run every trial and declutter round; returns (metrics, trial results in trial order).

    Trials are keyed by their index, so ``first_trial`` runs trials ``first_trial ..
    first_trial + evaluate.trials - 1``: the next ones after a run that stopped there, and the
    same outcomes as those trials of one longer run (``scripts/share_by_trials.py`` joins them).
    """
    from pipeline.evaluation import run as self_module
    from pipeline.parallel import map_items

    job = prepare_job(params, checkpoint, optima, repo_root, world_offset, results_mode, methods)
    ev = params.evaluate
    t = time.perf_counter()
    if first_trial < 0:
        raise MvpError(f"--first-trial {first_trial}: trials are numbered from 0")
    trials = range(first_trial, first_trial + ev.trials)
    tasks: list[tuple] = [("trial", g, i) for g in job.groups for i in trials]
    tasks += [("declutter", k) for k in range(ev.declutter_rounds)]
    done = map_items(
        self_module._task,
        tasks,
        compute,
        desc="evaluate (trials + declutter rounds)",
        shared=job,
    )
    n_trials = len(tasks) - ev.declutter_rounds
    results, declutter = done[:n_trials], done[n_trials:]
    metrics = aggregate(results, declutter, params)
    metrics["timing"].update(
        {
            "wall_s": time.perf_counter() - t,
            "mean_declutter_round_s": float(np.mean([d["round_s"] for d in declutter]))
            if declutter
            else 0.0,
            "workers": compute.workers if compute.scheduler != "synchronous" else 1,
            "extra_views_per_trial": job.extra_views,
            "results_mode": results_mode,
            "first_trial": first_trial,
            "methods": list(job.methods if job.methods is not None else RESULTS_METHODS),
        }
    )
    return finite(metrics), results


CGN = "contact_graspnet"


def merge_detector(results: list, extra: list, detector: str) -> None:
    """Add ``detector``'s outcomes from a second pass (``extra``: the same trials, fewer methods)
    to ``results`` in place.  The pass must have seen the very same camera poses: a trial or view
    that differs means the two passes are not paired, and is an error, not a silent mix."""
    index = {(r.group, r.trial): r for r in results}
    for x in extra:
        r = index.get((x.group, x.trial))
        if r is None or r.object_id != x.object_id:
            raise MvpError(f"{detector} pass: trial {x.group}/{x.trial} is not in the main run")
        for m, v in x.views.items():
            main = r.views.get(m)
            if main is None or not np.array_equal(main.cam_pose, v.cam_pose):
                raise MvpError(
                    f"{detector} pass: trial {x.group}/{x.trial} method {m!r} looked from another "
                    "pose than the main run; the passes are not paired"
                )
            # new dicts: methods that share a pose share their dicts (dataclasses.replace), and a
            # method the pass did not run must not pick up its outcomes through them
            main.outcomes = {**main.outcomes, detector: v.outcomes[detector]}
            main.reasons = {**main.reasons, detector: v.reasons[detector]}
            if detector in v.best:
                main.best = {**main.best, detector: v.best[detector]}


def evaluate_results(
    params: Params,
    checkpoint: Path | str,
    optima: Mapping[str, Any],
    compute: ComputeConfig,
    repo_root: Path | str = ".",
    world_offset: tuple[float, float, float] | None = None,
    methods: tuple[str, ...] | None = None,
    first_trial: int = 0,
) -> tuple[dict, list, Params]:
    """``mvp results``: every trial with ``evaluate.detectors``, then (``results.cgn_trials``)
    Contact-GraspNet on the first trials' scenes and the ``results.cgn_methods`` views only, on
    the same poses.  ``methods`` (``initial`` first) narrows both passes to those relooks;
    both passes start at trial ``first_trial`` (see :func:`evaluate`).  Returns (metrics, trial
    results, the params the report reads)."""
    metrics, results = evaluate(
        params, checkpoint, optima, compute, repo_root, world_offset, True, methods, first_trial
    )
    r, ev = params.results, params.evaluate
    if r.cgn_trials == 0 or CGN in ev.detectors:
        return metrics, results, params
    from pipeline.grasps.contact_graspnet import INSTALL_HINT, available

    if not available():
        raise MvpError(f"results.cgn_trials={r.cgn_trials}: {INSTALL_HINT}; or pass --cgn-trials 0")
    p2 = params.model_copy(
        update={
            "evaluate": ev.model_copy(
                update={"detectors": (CGN,), "trials": min(r.cgn_trials, ev.trials)}
            )
        }
    )
    t = time.perf_counter()
    cgn_methods = tuple(m for m in r.cgn_methods if methods is None or m in methods)
    m2, extra = evaluate(
        p2, checkpoint, optima, compute, repo_root, world_offset, True, cgn_methods, first_trial
    )
    merge_detector(results, extra, CGN)
    p_all = params.model_copy(
        update={"evaluate": ev.model_copy(update={"detectors": (*ev.detectors, CGN)})}
    )
    merged = aggregate(results, [], p_all)
    merged["timing"] = {
        **metrics["timing"],
        CGN: {
            "wall_s": time.perf_counter() - t,
            "trials": m2["timing"]["trials"],
            "methods": list(cgn_methods),
            **{k: v for k, v in m2["timing"].items() if k.startswith("mean_")},
        },
    }
    return finite(merged), results, p_all
