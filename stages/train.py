"""``mvp train``: fit MVPNet on ``samples.zarr`` (logic: :func:`pipeline.training.train`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from pipeline.config import load_params
from stages._common import ParamsOpt, clean_errors


@clean_errors
def train(
    *,
    samples: Annotated[Path, typer.Option(help="samples store (Zarr) from `mvp samples`")] = Path(
        "data/samples.zarr"
    ),
    model_out: Annotated[Path, typer.Option(help="checkpoint to write")] = Path("models/mvpnet.pt"),
    metrics: Annotated[Path, typer.Option(help="final metrics JSON")] = Path("metrics/train.json"),
    live_dir: Annotated[Path, typer.Option(help="DVCLive folder (per-epoch plots)")] = Path(
        "dvclive/train"
    ),
    params: ParamsOpt = Path("params.yaml"),
) -> None:
    """Train MVPNet and report it beside the two reference predictors."""
    from pipeline.training import train as run_training  # torch import only when training

    p = load_params(params)
    seed = p.seed if p.train.seed is None else p.train.seed  # train.seed: a retrain, same samples
    result = run_training(samples, p.model, p.train, seed, model_out, metrics, live_dir)
    summary = {"test": result["test"], "reference": result["reference"]}
    typer.echo(json.dumps(summary | {"beats_references": result["beats_references"]}))


COMMAND = train
