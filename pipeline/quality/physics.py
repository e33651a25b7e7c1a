"""View qualities ``physics`` and ``physics_tsdf``: a view scores the grasps it gives that lift
the object in MuJoCo (docs/physics_labels.md).

``grasp`` and ``tsdf`` score a view by its detector's own scores, a proxy for what physics then
measures.  For the TSDF detector the proxy ranks views poorly: the fixed frontal view beats that
quality's optima by 6.3 SR-5 points on similar objects in the TSDF detector's physics
(docs/tsdf_labels.md).  These qualities measure the thing itself.  Each of ``scoring.repeats``
repeats runs the detector on the view (antipodal for ``physics``, TSDF for ``physics_tsdf``)
and executes its ``evaluate.top_n`` best grasps, each from the settled scene, with the
evaluation's gripper, ``evaluate.grip_force_n`` and ``evaluate.lift_m``.  The repeat scores the
fraction that lift the object, missing grasps counting as failures: the view's SR-5 as
``mvp results`` measures it.

The scene is the render stage's: the object alone at the view's ``obj_pose`` in
``scene`` (the cabinet), built from its mesh with ``objects``' density, mass range and friction,
with the gripper added, settled for ``physics.SETTLE_STEPS`` steps and captured.  Settling moves a
resting object by well under a millimetre.  One scene per object and pose is kept per process
(:func:`_scene`), so a worker builds one for each object it scores.  Physics is deterministic
and every grasp starts from the captured state, so a view's score depends on nothing but its
own generator: the scores are the same on any number of workers.

A view in the evaluation (the oracle's candidates, ``samples.label: scene``) is scored in the
same way: the object alone at its pose in that scene, its distractors left out.  Its mass is
then the density's at its scaled size, clipped to ``objects.mass_range_kg``, where the trial's
object has its catalog mass times the scale cubed.

A function with the quality signature gets no params: these two are built by
:func:`pipeline.quality.get_quality` with ``params`` and reach it through a
:func:`functools.partial`.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Literal

import numpy as np

from pipeline.config import Params, ScoringConfig
from pipeline.errors import MvpError
from pipeline.quality import StoredView

Detector = Literal["antipodal", "tsdf"]

# one scene per (object, pose) and process; a score-stage worker takes one object at a time
_SCENES: dict[tuple, object] = {}
_MAX_SCENES = 4


def _scene(view: StoredView, params: Params):
    """The :class:`pipeline.grasps.physics.GraspScene` of ``view``'s object at its pose."""
    from pipeline.grasps import physics
    from pipeline.sim.catalog import make_object
    from pipeline.sim.scene import Placement

    attrs = view.attrs
    try:
        mesh, scale = str(attrs["mesh"]), float(attrs["scale"])
        pose = np.asarray(attrs["obj_pose"], dtype=np.float64)
    except KeyError as err:
        raise MvpError(
            f"data/views/{view.object_id}: attribute {err.args[0]!r} missing; the physics "
            "quality rebuilds the object from it: re-run `mvp render`"
        ) from None
    if view.mesh_root is None:
        raise MvpError(
            f"scoring.quality=physics on object {view.object_id!r}: no mesh root to load "
            f"{mesh!r} from; pass --mesh-root (default: objects.mesh_dir)"
        )
    key = (
        view.object_id,
        mesh,
        scale,
        tuple(pose.tolist()),
        str(view.mesh_root),
        params.objects.model_dump_json(),
        params.scene.model_dump_json(),
        params.camera.model_dump_json(),
        params.evaluate.grip_force_n,
    )
    if key not in _SCENES:
        if len(_SCENES) >= _MAX_SCENES:
            _SCENES.pop(next(iter(_SCENES)))
        path = Path(view.mesh_root) / mesh
        obj = make_object(
            path, mesh, scale, str(attrs.get("group", "similar")), params.objects, False
        )
        _SCENES[key] = physics.build_scene(
            params.scene,
            params.camera,
            [Placement(obj, pose[:3], pose[3:])],
            params.evaluate.grip_force_n,
        )
    return _SCENES[key]


def _detector(view: StoredView, cfg: ScoringConfig, detector: Detector):
    """``rng -> Grasps``: one pass of ``detector`` over the stored view."""
    if detector == "antipodal":
        from pipeline.grasps import antipodal

        table = view.table_plane()
        return lambda rng: antipodal.detect(view.obj_points, view.scene_points, rng, cfg, table)
    from pipeline.quality.tsdf import detect_view, view_image

    image = view_image(view)
    return lambda rng: detect_view(view, rng, image)


def physics_quality(
    view: StoredView,
    rng: np.random.Generator,
    cfg: ScoringConfig,
    params: Params,
    detector: Detector = "antipodal",
) -> np.ndarray:
    """(cfg.repeats,) fractions of ``evaluate.top_n`` detected grasps that lift the object."""
    from pipeline.grasps.physics import execute_top
    from pipeline.sim import names

    gs = _scene(view, params)
    T_cam = np.eye(4)
    T_cam[:3, :3] = view.cam_rotation()
    T_cam[:3, 3] = view.cam_pose[:3]
    top_n = params.evaluate.top_n
    detect = _detector(view, cfg, detector)
    out = np.zeros(cfg.repeats)
    for r in range(cfg.repeats):
        g = detect(rng)
        done = execute_top(
            gs, T_cam, g.poses, g.widths, top_n, params.evaluate, names.object_body(0)
        )
        out[r] = sum(ok for ok, _ in done) / top_n
    return out


def physics_quality_fn(params: Params | None, detector: Detector):
    """The quality function of ``physics`` / ``physics_tsdf`` bound to ``params``."""
    if params is None:
        name = "physics" if detector == "antipodal" else "physics_tsdf"
        raise MvpError(
            f"scoring.quality={name!r} executes grasps in the scene and needs the params "
            "(scene, objects, evaluate): call get_quality(name, params)"
        )
    return functools.partial(physics_quality, params=params, detector=detector)
