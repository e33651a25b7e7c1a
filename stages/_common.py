"""Shared wiring for stage commands: params loading and the one-line error contract."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from pipeline.errors import MvpError

F = TypeVar("F", bound=Callable[..., Any])

ParamsOpt = Annotated[Path, typer.Option("--params", help="params file (YAML)", dir_okay=False)]


def clean_errors(fn: F) -> F:
    """Turn :class:`MvpError` into one ``error:`` line on stderr and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except MvpError as err:
            typer.echo(f"error: {err}", err=True)
            sys.exit(2)

    return wrapper  # type: ignore[return-value]


WorkersOpt = Annotated[int | None, typer.Option(help="override compute.workers")]
SchedulerOpt = Annotated[
    str | None,
    typer.Option(help="override compute.scheduler: local | synchronous | tcp://host:port"),
]


def compute_of(params: Any, workers: int | None, scheduler: str | None) -> Any:
    """``params.compute`` with the command-line overrides applied (validated)."""
    from pipeline.config import ComputeConfig

    update = {k: v for k, v in {"workers": workers, "scheduler": scheduler}.items() if v}
    return ComputeConfig.model_validate({**params.compute.model_dump(), **update})
