"""Simulation evaluation (paper §IV, Procedure 1) with baselines: stage ``evaluate`` and
``mvp results``.

One trial draws an object of its group and its pose exactly as a training sample does, builds
the scene with the gripper, settles it and captures S0, and draws the initial camera with the
samples stage's drawer.  Every relook method (:data:`relook.RELOOKS`, name -> function) then
picks one view from the initial observation:

* ``initial``    the initial camera itself;
* ``optimized``  MVPNet on the initial observation -> ΔT -> target pose (Eq. 2 inverted); a
                 position outside the admissible region is moved to the nearest admissible one
                 (counted as a clamp, with its reason) and re-aimed at the estimated centre;
* ``optimized_aimed`` the same predicted (clamped) position, looking at the estimated centre;
* ``random``     a random admissible view, looking at the estimated centre;
* ``heuristic``  frontal, mid distance, the highest elevation whose sight line clears the
                 compartment (a strong rule in this scene: docs/findings.md);
* ``oracle``     ``evaluate.oracle_views`` random admissible views rendered and scored with
                 ``scoring.quality``; the best one;
* ``label``      the object's Eq. 1 label view carried to its pose (the one reference that
                 needs the true pose, as the labels do; clamped and aimed with the estimate;
                 absent for objects without an optimum);
* ``world_mean`` the training set's mean world-frame optimum offset from the estimated centre,
                 clamped and aimed.

No other method is given the object's true pose: the admissible region of every relook and
every aim point is the object's centre as estimated from the initial cloud
(:func:`relook.estimated_centre`).

Modules, along the jobs: :mod:`.world` (scene and world set-up), :mod:`.relook` (the registry,
the admissible-region helpers, the oracle's scoring loop), :mod:`.trial` (the trial procedure),
:mod:`.declutter` (Table VIII), :mod:`.aggregate` (metrics and the deciding intervals),
:mod:`.report` (markdown and figures), :mod:`.run` (entry points).
"""

from __future__ import annotations

from pipeline.evaluation.aggregate import DECISIVE, SHARES, aggregate, method_counts
from pipeline.evaluation.declutter import DECLUTTER_OBJECTS, run_declutter
from pipeline.evaluation.relook import (
    CLAMP_REASONS,
    METHODS,
    PROBES,
    RELOOKS,
    RESULTS_METHODS,
    Decision,
    RelookContext,
    aimed_pose,
    clamp_reason,
    clamp_to_region,
    estimated_centre,
    heuristic_position,
    oracle_search,
    predict_view,
    quality_view,
    register_relook,
    score_view,
)
from pipeline.evaluation.report import report_markdown, write_figures, write_outputs, write_plots
from pipeline.evaluation.run import (
    eval_catalog,
    evaluate,
    prepare_job,
    results_params,
    world_mean_offset,
)
from pipeline.evaluation.trial import STREAM, TrialResult, ViewResult, run_trial
from pipeline.evaluation.world import (  # noqa: I001 (import order = dependency order)
    DETECTORS,
    GROUPS,
    MIN_MASK_PIXELS,
    DetectFn,
    Job,
    View,
    World,
    cam_matrix,
    default_executor,
    draw_scene,
    resolve_detectors,
)

__all__ = [
    "CLAMP_REASONS",
    "DECISIVE",
    "DECLUTTER_OBJECTS",
    "DETECTORS",
    "GROUPS",
    "METHODS",
    "MIN_MASK_PIXELS",
    "PROBES",
    "RELOOKS",
    "RESULTS_METHODS",
    "SHARES",
    "STREAM",
    "Decision",
    "DetectFn",
    "Job",
    "RelookContext",
    "TrialResult",
    "View",
    "ViewResult",
    "World",
    "aggregate",
    "aimed_pose",
    "cam_matrix",
    "clamp_reason",
    "clamp_to_region",
    "default_executor",
    "draw_scene",
    "estimated_centre",
    "eval_catalog",
    "evaluate",
    "heuristic_position",
    "method_counts",
    "oracle_search",
    "predict_view",
    "prepare_job",
    "quality_view",
    "register_relook",
    "report_markdown",
    "resolve_detectors",
    "results_params",
    "run_declutter",
    "run_trial",
    "score_view",
    "world_mean_offset",
    "write_figures",
    "write_outputs",
    "write_plots",
]
