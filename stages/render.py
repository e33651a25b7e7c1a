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
    """Render depth + segmentation of render.n_views admissible views per object (§III-A-1).

    At each of render.yaws_deg (the object turned about world z; default the canonical pose)."""
    from pipeline.config import load_params
    from pipeline.render import render_all

    p = load_params(params)
    compute = compute_of(p, workers, scheduler)
    ids = render_all(p, out, compute)
    yaws = p.render.yaws_deg
    at = "" if yaws == [0.0] else f" at each of {len(yaws)} yaws {yaws} deg"
    typer.echo(f"render: {len(ids)} objects x {p.render.n_views} views{at} -> {out}")


COMMAND = render
