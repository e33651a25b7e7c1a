"""``mvp evaluate``: Procedure 1 in MuJoCo (initial vs MVPNet relook + baselines, both detectors)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages._common import ParamsOpt, SchedulerOpt, WorkersOpt, clean_errors, compute_of


@clean_errors
def evaluate(
    *,
    checkpoint: Annotated[
        Path, typer.Option(help="trained model from `mvp train`", dir_okay=False)
    ] = Path("models/mvpnet.pt"),
    optima: Annotated[
        Path, typer.Option(help="optima JSON from `mvp optimum` (label error)", dir_okay=False)
    ] = Path("data/optima.json"),
    metrics: Annotated[
        Path, typer.Option(help="metrics JSON: SR-1/SR-5 per detector, group, method")
    ] = Path("metrics/evaluate.json"),
    report: Annotated[
        Path, typer.Option(help="markdown report (paper Table I + baselines)")
    ] = Path("reports/evaluate.md"),
    plots: Annotated[Path, typer.Option(help="folder of initial-vs-optimized PNGs")] = Path(
        "plots/evaluate"
    ),
    params: ParamsOpt = Path("params.yaml"),
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
) -> None:
    """Run the seeded trials and declutter rounds; write metrics, report and plots."""
    from pipeline.config import load_params
    from pipeline.errors import MvpError
    from pipeline.evaluation import evaluate as run_evaluation
    from pipeline.evaluation import write_outputs
    from pipeline.io import read_json

    p = load_params(params)
    compute = compute_of(p, workers, scheduler)
    if not optima.is_file():
        raise MvpError(f"--optima {optima}: no such file; run `dvc repro optimum` first")
    try:
        opt = read_json(optima)
    except ValueError as err:
        raise MvpError(
            f"--optima {optima}: not valid JSON ({err}); rerun `dvc repro optimum`"
        ) from None
    if not isinstance(opt, dict):
        raise MvpError(f"--optima {optima}: expected an object keyed by object id")
    m, results = run_evaluation(p, checkpoint, opt, compute)
    write_outputs(m, results, p, metrics, report, plots)
    for det in p.evaluate.detectors:
        for group, row in m[det].items():
            typer.echo(
                f"evaluate [{det}/{group}]: SR-5 initial {row['initial']['sr5']:.1f} -> "
                f"optimized {row['optimized']['sr5']:.1f} (heuristic {row['heuristic']['sr5']:.1f}, "
                f"oracle {row['oracle']['sr5']:.1f})"
            )
    typer.echo(
        f"evaluate: {m['timing']['mean_trial_s']:.2f} s/trial -> {metrics}, {report}, {plots}"
    )


COMMAND = evaluate
