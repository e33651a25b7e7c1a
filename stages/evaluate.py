"""``mvp evaluate``: Procedure 1 in MuJoCo (initial vs MVPNet relook + baselines, both detectors)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages._common import ParamsOpt, SchedulerOpt, WorkersOpt, clean_errors, compute_of

CheckpointOpt = Annotated[Path, typer.Option(help="trained model from `mvp train`", dir_okay=False)]
OptimaOpt = Annotated[
    Path,
    typer.Option(help="optima JSON from `mvp optimum` (label view, label error)", dir_okay=False),
]
SamplesOpt = Annotated[
    Path, typer.Option(help="samples store from `mvp samples` (the world_mean relook's offset)")
]


def read_optima(optima: Path) -> dict:
    """``data/optima.json`` as a dict keyed by object id; :class:`MvpError` with the fix."""
    from pipeline.errors import MvpError
    from pipeline.io import read_json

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
    return opt


def echo_summary(m: dict, p, name: str, outputs: str) -> None:
    for det in p.evaluate.detectors:
        for group, row in m[det].items():
            shown = ("optimized", "heuristic", "oracle", "label", "label_yaw")
            others = ", ".join(f"{k} {row[k]['sr5']:.1f}" for k in shown if k in row)
            typer.echo(
                f"{name} [{det}/{group}]: SR-5 initial {row['initial']['sr5']:.1f} -> {others}"
            )
    typer.echo(f"{name}: {m['timing']['mean_trial_s']:.2f} s/trial -> {outputs}")


@clean_errors
def evaluate(
    *,
    checkpoint: CheckpointOpt = Path("models/mvpnet.pt"),
    optima: OptimaOpt = Path("data/optima.json"),
    samples: SamplesOpt = Path("data/samples.zarr"),
    metrics: Annotated[
        Path, typer.Option(help="metrics JSON: SR-1/SR-5 per detector, group, method")
    ] = Path("metrics/evaluate.json"),
    report: Annotated[
        Path, typer.Option(help="markdown report (paper Table I + baselines)")
    ] = Path("reports/evaluate.md"),
    plots: Annotated[
        Path, typer.Option(help="folder of figures and initial-vs-optimized PNGs")
    ] = Path("plots/evaluate"),
    params: ParamsOpt = Path("params.yaml"),
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
) -> None:
    """Run the seeded trials and declutter rounds; write metrics, report and plots."""
    from pipeline.config import load_params
    from pipeline.evaluation import evaluate as run_evaluation
    from pipeline.evaluation import world_mean_offset, write_outputs

    p = load_params(params)
    compute = compute_of(p, workers, scheduler)
    opt = read_optima(optima)
    offset = world_mean_offset(samples)
    m, results = run_evaluation(p, checkpoint, opt, compute, world_offset=offset)
    write_outputs(m, results, p, metrics, report, plots)
    echo_summary(m, p, "evaluate", f"{metrics}, {report}, {plots}")


COMMAND = evaluate
