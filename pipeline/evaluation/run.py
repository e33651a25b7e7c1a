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
from pipeline.evaluation.relook import METHODS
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
) -> Job:
    """Validate inputs before any trial runs: checkpoint vs model config, detectors, groups,
    the novel mesh folder."""
    from pipeline.inference import load_model

    load_model(checkpoint, params.model)  # MvpError: missing, foreign or other model config
    resolve_detectors(params.evaluate.detectors)
    cat = eval_catalog(params, repo_root)
    groups = {g: tuple(i for i, o in enumerate(cat) if o.group == g) for g in GROUPS}
    groups = {g: v for g, v in groups.items() if v}
    if not groups:
        raise MvpError("objects: the catalog is empty; check objects.mesh_dir")
    n_views = len(METHODS) * params.evaluate.trials * len(groups)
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


def _task(args: tuple) -> Any:
    """One dask task: a trial ("trial", job, group, i) or a declutter round ("declutter", job, k).
    Both kinds go through one map_items call, so the workers (and their caches) start once."""
    if args[0] == "trial":
        _, job, group, i = args
        return T.run_trial(job, group, i)
    _, job, k = args
    return D.run_declutter(job, k)


def evaluate(
    params: Params,
    checkpoint: Path | str,
    optima: Mapping[str, Any],
    compute: ComputeConfig,
    repo_root: Path | str = ".",
    world_offset: tuple[float, float, float] | None = None,
    results_mode: bool = False,
) -> tuple[dict, list]:
    """Run every trial and declutter round; returns (metrics, trial results in trial order)."""
    from pipeline.evaluation import run as self_module
    from pipeline.parallel import map_items

    job = prepare_job(params, checkpoint, optima, repo_root, world_offset, results_mode)
    ev = params.evaluate
    t = time.perf_counter()
    tasks: list[tuple] = [("trial", job, g, i) for g in job.groups for i in range(ev.trials)]
    tasks += [("declutter", job, k) for k in range(ev.declutter_rounds)]
    done = map_items(self_module._task, tasks, compute, desc="evaluate (trials + declutter rounds)")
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
        }
    )
    return finite(metrics), results
