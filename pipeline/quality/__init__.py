"""View-quality functions and their registry (paper §III-A-1: "the viewpoint quality evaluation
function can be customized accordingly").

A quality function scores one rendered view of one object::

    def my_quality(view: StoredView, rng: np.random.Generator, cfg: ScoringConfig) -> np.ndarray:
        '''Return (cfg.repeats,) float scores in [0, 1], one per repeat (finite, never NaN).'''

``view`` holds that view's arrays (camera frame, metres, padding removed) and its object group's
attributes (see :class:`StoredView`); ``rng`` is the view's own generator, keyed by
(seed, "score", object id, view index), so results never depend on worker count; ``cfg`` is the
``scoring`` params section.  A deterministic function returns the same value for every repeat.
The score stage keeps the (K, R) raw scores and their mean over repeats per view.

``scoring.quality`` names the function: a registered name (:data:`QUALITY`: ``grasp``, the
default, ``visible_surface``, ``tsdf``, ``contact_graspnet``, and ``physics`` and
``physics_tsdf``, which execute the view's grasps in MuJoCo and so also read the ``scene``,
``objects`` and ``evaluate`` params) or a dotted path ``package.module:function`` to a function
with the signature above.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import Params, ScoringConfig
from pipeline.errors import MvpError
from pipeline.geometry import quat_to_matrix, table_plane

QualityFn = Callable[["StoredView", np.random.Generator, ScoringConfig], np.ndarray]


@dataclass(frozen=True)
class StoredView:
    """One view of one object, as the render stage stored it (``pipeline.dataset.schema``).

    object_id:    the object's group name in ``data/views/``
    view:         view index k in [0, K)
    obj_points:   (n, 3) float32 object cloud, OpenCV camera frame, metres (n = obj_count[k])
    scene_points: (m, 3) float32 table/wall points near the object, camera frame
    cam_pose:     (7,) float64 OpenCV camera frame in the world: xyz + quaternion w-x-y-z
    attrs:        the object group's attributes (``intrinsics``, ``obj_pose``, ``table_z``,
                  ``extent``, ``mesh``, ``scale``, ...)
    mesh_root:    folder the ``mesh`` attribute is relative to, or None when not given
    """

    object_id: str
    view: int
    obj_points: np.ndarray
    scene_points: np.ndarray
    cam_pose: np.ndarray
    attrs: Mapping[str, Any]
    mesh_root: Path | None = None

    def cam_rotation(self) -> np.ndarray:
        """(3, 3) world <- camera rotation."""
        return quat_to_matrix(np.asarray(self.cam_pose[3:], dtype=np.float64))

    def table_plane(self) -> tuple[np.ndarray, float] | None:
        """The table top z = ``table_z`` (world) as n.p + d = 0 in the camera frame, n up."""
        if self.attrs.get("table_z") is None:
            return None
        return table_plane(self.cam_pose, float(self.attrs["table_z"]))

    def intrinsics(self) -> tuple[float, float, float, float, int, int]:
        """(fx, fy, cx, cy, width, height) from the ``intrinsics`` attribute (dict or list)."""
        k = self.attrs.get("intrinsics")
        if isinstance(k, Mapping):
            k = [k.get(name) for name in ("fx", "fy", "cx", "cy", "width", "height")]
        if k is None or len(k) != 6 or any(v is None for v in k):
            raise MvpError(
                f"data/views/{self.object_id}: attribute 'intrinsics' must hold fx fy cx cy "
                "width height; re-run `mvp render`"
            )
        fx, fy, cx, cy, w, h = k
        return float(fx), float(fy), float(cx), float(cy), int(w), int(h)


def scene_view(
    obj,
    scale: float,
    obj_pose: np.ndarray,
    intrinsics: Mapping[str, Any],
    table_z: float,
    obj_points: np.ndarray,
    scene_points: np.ndarray,
    cam_pose: np.ndarray,
    k: int = 0,
) -> StoredView:
    """A view rendered in a scene (an evaluation trial's, or a training sample's for
    ``samples.label: scene``) as quality functions see a stored one.  ``obj`` is the catalog
    object (``pipeline.sim.catalog``) shown at ``scale`` times its own; its mesh is named relative
    to its own folder, so meshes of any folder (``evaluate.novel_mesh_dir``) work."""
    attrs = {
        "object_id": obj.object_id,
        "group": obj.group,
        "mesh": obj.mesh_path.name,
        "scale": obj.scale * scale,
        "obj_pose": [float(v) for v in obj_pose],
        "intrinsics": dict(intrinsics),
        "table_z": float(table_z),
        "extent": [float(v) for v in obj.extent * scale],
        "mass_kg": obj.mass_kg,
    }
    return StoredView(
        object_id=obj.object_id,
        view=k,
        obj_points=obj_points,
        scene_points=scene_points,
        cam_pose=cam_pose,
        attrs=attrs,
        mesh_root=obj.mesh_path.parent,
    )


# The name quality functions imported before it said what it holds: kept for user functions
# registered by dotted path that import it (the package itself uses StoredView).
ViewObservation = StoredView


def _grasp(params: Params | None = None) -> QualityFn:
    from pipeline.quality.grasp import grasp_quality

    return grasp_quality


def _visible_surface(params: Params | None = None) -> QualityFn:
    from pipeline.quality.visible_surface import visible_surface_quality

    return visible_surface_quality


def _tsdf(params: Params | None = None) -> QualityFn:
    from pipeline.quality.tsdf import tsdf_quality

    return tsdf_quality


def _contact_graspnet(params: Params | None = None) -> QualityFn:
    from pipeline.grasps.contact_graspnet import require
    from pipeline.quality.contact_graspnet import contact_graspnet_quality

    require()  # MvpError naming `make setup-cgn` before any view is scored

    return contact_graspnet_quality


def _physics(params: Params | None = None) -> QualityFn:
    from pipeline.quality.physics import physics_quality_fn

    return physics_quality_fn(params, "antipodal")


def _physics_tsdf(params: Params | None = None) -> QualityFn:
    from pipeline.quality.physics import physics_quality_fn

    return physics_quality_fn(params, "tsdf")


QUALITY: dict[str, Callable[[Params | None], QualityFn]] = {
    "grasp": _grasp,
    "visible_surface": _visible_surface,
    "tsdf": _tsdf,  # the TSDF detector's scores (docs/tsdf_labels.md)
    "contact_graspnet": _contact_graspnet,  # optional extra: `make setup-cgn`
    # grasps executed in MuJoCo (docs/physics_labels.md); they need the params
    "physics": _physics,
    "physics_tsdf": _physics_tsdf,
}

# the qualities that read params beyond ``scoring`` (the scene, objects and evaluate sections)
NEEDS_PARAMS = frozenset({"physics", "physics_tsdf"})


def get_quality(
    name: str, params: Params | None = None, field: str = "scoring.quality"
) -> QualityFn:
    """Resolve ``scoring.quality``: a name in :data:`QUALITY` or ``package.module:function``.

    ``params`` are the run's: the qualities of :data:`NEEDS_PARAMS` are bound to them, and
    raise :class:`MvpError` without them.  ``field`` names the parameter in the errors
    (``scoring.refine`` for the refining quality)."""
    if name in QUALITY:
        return QUALITY[name](params)
    if ":" in name:
        module_name, _, attr = name.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as err:
            raise MvpError(
                f"{field}={name!r}: cannot import module {module_name!r} ({err}); "
                "make it importable (installed or on PYTHONPATH)"
            ) from None
        fn = getattr(module, attr, None)
        if not callable(fn):
            raise MvpError(f"{field}={name!r}: module {module_name!r} has no function {attr!r}")
        return fn
    raise MvpError(
        f"{field}={name!r} is not registered; use one of {sorted(QUALITY)} or a "
        "dotted path 'package.module:function'"
    )


def mean_quality(
    fn: QualityFn, view: StoredView, rng: np.random.Generator, cfg: ScoringConfig
) -> float:
    """A view's quality: the mean over ``cfg.repeats`` of ``fn``'s checked scores; 0 for a view
    in which the object is unseen (no points), without calling ``fn``."""
    if len(view.obj_points) == 0:
        return 0.0
    return float(np.mean(check_scores(fn(view, rng, cfg), view, cfg)))


def check_scores(
    scores: Any, view: StoredView, cfg: ScoringConfig, field: str = "scoring.quality"
) -> np.ndarray:
    """Validate a quality function's output: (repeats,) finite floats in [0, 1]."""
    where = f"{field}={cfg.quality!r} on object {view.object_id!r} view {view.view}"
    arr = np.asarray(scores, dtype=np.float64)
    if arr.shape != (cfg.repeats,):
        raise MvpError(f"{where}: returned shape {arr.shape}, expected ({cfg.repeats},)")
    if not np.all(np.isfinite(arr)):
        raise MvpError(f"{where}: returned NaN/inf {arr.tolist()}; it must return finite scores")
    if np.any(arr < 0) or np.any(arr > 1):
        raise MvpError(f"{where}: returned {arr.tolist()}, outside [0, 1]")
    return arr
