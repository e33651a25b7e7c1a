"""``mvp score``: every view of every object through ``scoring.quality`` -> ``data/scores/``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages._common import ParamsOpt, SchedulerOpt, WorkersOpt, clean_errors, compute_of


@clean_errors
def score(
    *,
    views: Annotated[
        Path, typer.Option("--views", help="views Zarr group from `mvp render`", exists=True)
    ] = Path("data/views"),
    scores: Annotated[
        Path, typer.Option("--scores", help="output Zarr group (one subgroup per object)")
    ] = Path("data/scores"),
    params: ParamsOpt = Path("params.yaml"),
    mesh_root: Annotated[
        Path | None,
        typer.Option("--mesh-root", help="catalog root of the meshes (default: objects.mesh_dir)"),
    ] = None,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
) -> None:
    """Score each view: scoring.repeats detections, top-k mean (paper §III-A-1).

    With scoring.refine (e.g. physics), that quality then rescores each object's
    scoring.refine_top best views, and the other views score 0."""
    from pipeline.config import load_params
    from pipeline.scoring import score_all

    p = load_params(params)
    compute = compute_of(p, workers, scheduler)
    root = mesh_root
    if root is None:  # quality functions that read meshes find them here
        from pipeline.sim.catalog import mesh_root as catalog_root

        root = catalog_root(p.objects)
    ids = score_all(views, scores, p.scoring, compute, p.seed, root, params=p)
    q = p.scoring.quality
    if p.scoring.refine is not None:
        q += f", its best {p.scoring.refine_top} per object by {p.scoring.refine}"
    typer.echo(f"score: {len(ids)} objects ({q}, {p.scoring.repeats} repeats) -> {scores}")


COMMAND = score
