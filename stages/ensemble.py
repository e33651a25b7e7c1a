"""``mvp ensemble``: several trained checkpoints of one config -> one that answers as their mean."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from stages._common import clean_errors


@clean_errors
def ensemble(
    *,
    member: Annotated[
        list[Path],
        typer.Option(
            exists=True,
            dir_okay=False,
            help="a member checkpoint (repeat: at least two, e.g. the same params trained with "
            "other train.seed values)",
        ),
    ],
    out: Annotated[Path, typer.Option(dir_okay=False, help="ensemble checkpoint to write")],
) -> None:
    """Join checkpoints of one model config into an ensemble: its Δt is the members' mean, its Δq
    their normalised mean (docs/ensemble.md).  `mvp evaluate`, `mvp results` and `mvp predict`
    read it as one network; each decision runs every member."""
    import torch

    from pipeline.inference import ensemble_payload
    from pipeline.io import atomic_file

    payload = ensemble_payload(member)
    with atomic_file(out) as tmp:
        torch.save(payload, tmp)
    summary = {
        "members": [str(p) for p in member],
        "params_hash": payload["params_hash"],
        "out": str(out),
    }
    typer.echo(json.dumps(summary))


COMMAND = ensemble
