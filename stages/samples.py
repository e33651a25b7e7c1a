"""``mvp samples``: domain-randomised (mask, cloud, ΔT) samples -> ``data/samples.zarr``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages._common import ParamsOpt, SchedulerOpt, WorkersOpt, clean_errors, compute_of


@clean_errors
def samples(
    *,
    optima: Annotated[
        Path, typer.Option(help="optima JSON from `mvp optimum`", exists=True, dir_okay=False)
    ] = Path("data/optima.json"),
    out: Annotated[Path, typer.Option(help="output Zarr store (train/ and test/ groups)")] = Path(
        "data/samples.zarr"
    ),
    summary: Annotated[
        Path, typer.Option(help="JSON summary: counts per object, rejections")
    ] = Path("metrics/samples.json"),
    params: ParamsOpt = Path("params.yaml"),
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
) -> None:
    """Randomise object pose/scale and the initial camera; label with paper Eq. 1-2."""
    from pipeline.config import load_params
    from pipeline.dataset.samples import generate_samples
    from pipeline.errors import MvpError
    from pipeline.io import read_json

    p = load_params(params)
    compute = compute_of(p, workers, scheduler)
    try:
        opt = read_json(optima)
    except ValueError as err:
        raise MvpError(f"{optima}: not valid JSON ({err}); rerun `dvc repro optimum`") from None
    s = generate_samples(p, opt, out, summary, compute)
    typer.echo(f"samples: {s['splits']} -> {out}; rejected draws {s['rejected']}")


COMMAND = samples
