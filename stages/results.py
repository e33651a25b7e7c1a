"""``mvp results`` (``make results``): the evaluation at power on the cached model and optima.

Not a DVC stage: it reads the ``evaluate`` stage's inputs (model, optima, samples) and runs the
same trials with ``results.*`` applied (``results.trials`` paired trials per group, a
``results.oracle_views`` oracle, no decluttering, no per-view quality scoring), writing
``metrics/results.json``, ``reports/results.md`` and ``plots/results/``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages._common import ParamsOpt, SchedulerOpt, WorkersOpt, clean_errors, compute_of
from stages.evaluate import CheckpointOpt, OptimaOpt, SamplesOpt, echo_summary, read_optima


@clean_errors
def results(
    *,
    checkpoint: CheckpointOpt = Path("models/mvpnet.pt"),
    optima: OptimaOpt = Path("data/optima.json"),
    samples: SamplesOpt = Path("data/samples.zarr"),
    metrics: Annotated[Path, typer.Option(help="metrics JSON (shaped like evaluate's)")] = Path(
        "metrics/results.json"
    ),
    report: Annotated[Path, typer.Option(help="markdown report")] = Path("reports/results.md"),
    plots: Annotated[Path, typer.Option(help="folder of figures")] = Path("plots/results"),
    trials: Annotated[int | None, typer.Option(help="override results.trials")] = None,
    cgn_trials: Annotated[
        int | None,
        typer.Option(help="override results.cgn_trials (Contact-GraspNet's trials; 0 = off)"),
    ] = None,
    first_trial: Annotated[
        int,
        typer.Option(
            min=0,
            help="the first trial's index: run trials FIRST .. FIRST+trials-1 per group, the "
            "continuation of a run that stopped at FIRST (join them with "
            "scripts/share_by_trials.py)",
        ),
    ] = 0,
    methods: Annotated[
        str | None,
        typer.Option(
            help="comma-separated relooks to run, 'initial' first (default: all but the "
            "probes label_jitter10, label_jitter20, label_mean_half), e.g. "
            "initial,label,label_yaw to compare label designs on the same trials"
        ),
    ] = None,
    params: ParamsOpt = Path("params.yaml"),
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
) -> None:
    """Run results.trials paired trials per group; write metrics, report and figures."""
    from pipeline.config import ResultsConfig, load_params
    from pipeline.evaluation import results_params, world_mean_offset, write_outputs
    from pipeline.evaluation.run import evaluate_results

    p = load_params(params)
    over = {k: v for k, v in (("trials", trials), ("cgn_trials", cgn_trials)) if v is not None}
    if over:
        r = ResultsConfig.model_validate({**p.results.model_dump(), **over})
        p = p.model_copy(update={"results": r})
    p = results_params(p)
    compute = compute_of(p, workers, scheduler)
    opt = read_optima(optima)
    offset = world_mean_offset(samples)
    chosen = None if methods is None else tuple(m.strip() for m in methods.split(",") if m.strip())
    m, res, p = evaluate_results(
        p, checkpoint, opt, compute, world_offset=offset, methods=chosen, first_trial=first_trial
    )
    write_outputs(m, res, p, metrics, report, plots, title="Results")
    echo_summary(m, p, "results", f"{metrics}, {report}, {plots}")


COMMAND = results
