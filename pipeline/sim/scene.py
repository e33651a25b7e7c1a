"""The viewpoint-constrained scene, built with ``mujoco.MjSpec``.

A table, a semi-enclosed cabinet compartment on it (back wall, side walls, ceiling; open at the
front, see :mod:`pipeline.sim.layout`) or nothing (``open_table``), lights, the camera
``view`` and one or more objects, each a body with a free joint whose geom is its convex hull
(rendered and collided alike).  The offscreen buffer is sized from the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from pipeline.config import CameraConfig, SceneConfig
from pipeline.sim import names
from pipeline.sim.catalog import CatalogObject
from pipeline.sim.layout import Layout

TABLE_HALF = (0.45, 0.45, 0.02)
OBJECT_RGBA = (0.85, 0.45, 0.15, 1.0)
WALL_RGBA = (0.75, 0.72, 0.68, 1.0)


@dataclass(frozen=True)
class Placement:
    """An object in the scene: its pose (world) and scale factor on the catalog geometry."""

    obj: CatalogObject
    pos: np.ndarray  # (3,) bbox centre, world
    quat: np.ndarray  # (4,) w-x-y-z
    scale: float = 1.0
    rgba: tuple[float, float, float, float] = OBJECT_RGBA


def _contact(geom: mujoco.MjsGeom, friction: float) -> None:
    geom.condim = 4
    geom.friction = np.array([friction, 0.01, 0.0001])


def build_spec(
    scene: SceneConfig, camera: CameraConfig, placements: list[Placement]
) -> mujoco.MjSpec:
    """MjSpec of the scene with ``placements[0]`` as the target (body ``obj_0``)."""
    lay = Layout.from_config(scene)
    spec = mujoco.MjSpec()
    spec.modelname = "mvp_scene"
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    # no multisampling: averaged ID colours at silhouettes would read as other geoms' ids
    spec.visual.quality.offsamples = 0
    spec.visual.global_.offwidth = int(camera.width)
    spec.visual.global_.offheight = int(camera.height)
    # znear/zfar are fractions of stat.extent: pin the extent to 1 m so they read in metres
    spec.stat.extent = 1.0
    spec.visual.map.znear = camera.near_m
    spec.visual.map.zfar = camera.far_m
    wb = spec.worldbody

    light = wb.add_light()
    light.pos = np.array([0.3, -1.0, 1.5])
    light.dir = np.array([-0.2, 0.6, -0.8])
    light.castshadow = False
    light2 = wb.add_light()
    light2.pos = np.array([-0.5, -0.6, 1.2])
    light2.dir = np.array([0.3, 0.4, -0.8])
    light2.castshadow = False

    table = wb.add_geom()
    table.name = names.TABLE
    table.type = mujoco.mjtGeom.mjGEOM_BOX
    table.size = np.array(TABLE_HALF)
    table.pos = np.array([0.0, 0.1, lay.table_z - TABLE_HALF[2]])
    table.rgba = np.array([0.55, 0.4, 0.3, 1.0])
    _contact(table, 1.0)

    for i, (c, h) in enumerate(lay.wall_boxes()):
        g = wb.add_geom()
        g.name = f"{names.WALL_PREFIX}{i}"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = h
        g.pos = c
        g.rgba = np.array(WALL_RGBA)
        _contact(g, 1.0)

    cam = wb.add_camera()
    cam.name = names.CAMERA
    cam.fovy = camera.fovy_deg
    cam.pos = np.array([0.0, -0.5, lay.table_z + 0.1])

    for i, pl in enumerate(placements):
        mesh = spec.add_mesh()
        mesh.name = f"{names.OBJECT_MESH_PREFIX}{i}"
        mesh.uservert = (pl.obj.hull_vertices * pl.scale).astype(np.float32).ravel()
        mesh.userface = pl.obj.hull_faces.astype(np.int32).ravel()
        body = wb.add_body()
        body.name = names.object_body(i)
        body.pos = np.asarray(pl.pos, dtype=np.float64)
        body.quat = np.asarray(pl.quat, dtype=np.float64)
        body.add_freejoint()
        g = body.add_geom()
        g.type = mujoco.mjtGeom.mjGEOM_MESH
        g.meshname = mesh.name
        g.mass = pl.obj.mass_kg * pl.scale**3
        g.rgba = np.array(pl.rgba)
        _contact(g, pl.obj.friction)
    return spec


def object_geom_ids(model: mujoco.MjModel, i: int = 0) -> np.ndarray:
    """Geom ids belonging to object body ``obj_i``."""
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, names.object_body(i))
    return np.flatnonzero(model.geom_bodyid == bid)


def rest_height(obj: CatalogObject, quat: np.ndarray, scale: float = 1.0) -> float:
    """Height of the bbox centre above the table when the hull rests at orientation ``quat``."""
    from pipeline.geometry import quat_to_matrix

    v = obj.hull_vertices * scale @ quat_to_matrix(quat).T
    return float(-v[:, 2].min())
