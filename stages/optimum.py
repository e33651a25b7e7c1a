"""``mvp optimum``: DBSCAN over the best views -> ``data/optima.json`` + ``plots/views/``."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Annotated

import typer

from stages._common import ParamsOpt, SchedulerOpt, WorkersOpt, clean_errors, compute_of


@clean_errors
def optimum(
    *,
    views: Annotated[
        Path, typer.Option("--views", help="views Zarr group from `mvp render`", exists=True)
    ] = Path("data/views"),
    scores: Annotated[
        Path, typer.Option("--scores", help="scores Zarr group from `mvp score`", exists=True)
    ] = Path("data/scores"),
    optima: Annotated[
        Path, typer.Option("--optima", help="output JSON: optimum per object id", dir_okay=False)
    ] = Path("data/optima.json"),
    plots: Annotated[
        Path, typer.Option("--plots", help="output folder of per-object view-score figures")
    ] = Path("plots/views"),
    params: ParamsOpt = Path("params.yaml"),
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
) -> None:
    """Each object's optimum view (Eq. 1): the largest DBSCAN cluster of its best views.

    The cluster of the optimum.top_m best-scored views, in the object frame; optimum.top_m <= 4
    takes each object's best single view.  The figures are drawn on the compute workers."""
    from pipeline.config import load_params
    from pipeline.optimum import NEIGHBOURS, run_optimum

    p = load_params(params)
    res = run_optimum(views, scores, optima, plots, p.optimum, compute_of(p, workers, scheduler))
    counts = Counter(r["status"] for r in res.values())
    typer.echo(f"optimum: {len(res)} objects {dict(sorted(counts.items()))} -> {optima}")
    if p.optimum.top_m <= NEIGHBOURS:
        typer.echo(
            f"optimum: optimum.top_m={p.optimum.top_m} (<= {NEIGHBOURS}) asks for each object's "
            "best single view, recorded as status 'fallback' (docs/results.md, 'Best-view labels')"
        )


COMMAND = optimum
