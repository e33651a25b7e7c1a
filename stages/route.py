"""``mvp route``: a primary checkpoint and a wall network -> one checkpoint that routes between them."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from stages._common import clean_errors


@clean_errors
def route(
    *,
    primary: Annotated[
        Path,
        typer.Option(
            exists=True,
            dir_okay=False,
            help="the network that decides first, e.g. one trained with samples.keep_walls: true",
        ),
    ],
    wall: Annotated[
        Path,
        typer.Option(
            exists=True,
            dir_okay=False,
            help="the network that answers at the wall poses, e.g. one trained on "
            "samples.label: eq1_admissible with samples.wall_share: 1",
        ),
    ],
    out: Annotated[Path, typer.Option(dir_okay=False, help="routed checkpoint to write")],
    test: Annotated[
        Path | None,
        typer.Option(
            exists=True,
            dir_okay=False,
            help="a third network whose raw prediction decides instead of the primary's, e.g. one "
            "trained with samples.keep_walls: true beside a default primary (each decision then "
            "runs two networks)",
        ),
    ] = None,
    on: Annotated[
        str,
        typer.Option(
            help="comma-separated reasons the primary's view must leave the region by for the "
            "wall network to answer: non_finite, azimuth, elevation, distance, sight_line (the "
            "default: the two by which a wall pose's label leaves it)"
        ),
    ] = "azimuth,sight_line",
) -> None:
    """Join a primary network and a wall network into one checkpoint (docs/wall_policy.md). The
    relook runs the primary; wherever its raw prediction leaves the admissible region (by one of
    the reasons `--on`), the wall network answers from the same observation. With `--test`, a
    third network's prediction makes that test and the primary answers where it passes. `mvp evaluate` and `mvp results` read it as one
    network; `mvp predict` refuses it, since the choice needs the admissible region."""
    import torch

    from pipeline.inference import routed_payload
    from pipeline.io import atomic_file

    reasons = [r.strip() for r in on.split(",") if r.strip()]
    payload = routed_payload(primary, wall, reasons, test)
    with atomic_file(out) as tmp:
        torch.save(payload, tmp)
    summary = {
        "primary": str(primary),
        "wall": str(wall),
        "test": None if test is None else str(test),
        "on": payload["routed"]["on"],
        "params_hash": payload["params_hash"],
        "out": str(out),
    }
    typer.echo(json.dumps(summary))


COMMAND = route
