"""``mvp render``: candidate views of every catalog object -> ``data/views/``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages._common import ParamsOpt, SchedulerOpt, WorkersOpt, clean_errors, compute_of


@clean_errors
def render(
    *,
    out: Annotated[
        Path, typer.Option("--out", help="output Zarr group (one subgroup per object)")
    ] = Path("data/views"),
    params: ParamsOpt = Path("params.yaml"),
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
) -> None:
    """Render depth + segmentation of render.n_views admissible views per object (paper §III-A-1)."""
    from pipeline.config import load_params
    from pipeline.render import render_all

    p = load_params(params)
    compute = compute_of(p, workers, scheduler)
    ids = render_all(p, out, compute)
    typer.echo(f"render: {len(ids)} objects x {p.render.n_views} views -> {out}")


COMMAND = render
