"""Shared fixtures: tiny meshes written as OBJ text and a tiny params file."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from pipeline.isa import pin_isa  # noqa: E402

pin_isa()  # before numpy, torch and mujoco load, as in every `mvp` command (pipeline/isa.py)

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402

from pipeline import bench  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TINY_PROFILE = REPO / "profiles" / "tiny.yaml"


def box_obj(half: tuple[float, float, float]) -> str:
    """A closed box mesh as OBJ text (units as given): :func:`pipeline.bench.box_obj` with the
    inward winding these meshes always had (the pipeline tests' artifacts hash their text)."""
    return bench.box_obj(half, inward=True)


def prism_obj(radius: float, half_h: float, n: int = 12) -> str:
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    lines = [f"v {radius * np.cos(a)} {radius * np.sin(a)} {-half_h}" for a in ang]
    lines += [f"v {radius * np.cos(a)} {radius * np.sin(a)} {half_h}" for a in ang]
    for i in range(n):
        j = (i + 1) % n
        lines += [f"f {i + 1} {j + 1} {j + n + 1}", f"f {i + 1} {j + n + 1} {i + n + 1}"]
    for i in range(1, n - 1):
        lines += [f"f 1 {i + 2} {i + 1}", f"f {n + 1} {n + i + 1} {n + i + 2}"]
    return "\n".join(lines) + "\n"


@pytest.fixture
def mesh_dir(tmp_path: Path) -> Path:
    """Four small meshes in centimetres (mesh_scale 0.01): 3 similar + 1 novel."""
    d = tmp_path / "meshes"
    d.mkdir()
    (d / "box_a.obj").write_text(box_obj((2.5, 2.5, 5.0)))
    (d / "box_b.obj").write_text(box_obj((4.0, 2.0, 2.5)))
    (d / "prism.obj").write_text(prism_obj(2.5, 4.0))
    (d / "box_c.obj").write_text(box_obj((2.0, 3.0, 3.0)))
    return d


def tiny_params(mesh_dir: Path, **overrides) -> dict:
    raw = yaml.safe_load(TINY_PROFILE.read_text())
    raw["objects"]["mesh_dir"] = str(mesh_dir)
    for dotted, value in overrides.items():
        sec, key = dotted.split("__")
        raw.setdefault(sec, {})[key] = value
    return raw


@pytest.fixture
def params_file(tmp_path: Path, mesh_dir: Path):
    """Factory: write a tiny params.yaml (overrides as section__key=value) and return its path."""

    def make(**overrides) -> Path:
        p = tmp_path / "params.yaml"
        p.write_text(yaml.safe_dump(tiny_params(mesh_dir, **overrides)))
        return p

    return make


def front_view(params):
    """(view, centre, layout): an observation of a small cloud at the compartment's object
    position from 0.46 m in front of it (elevation 12.5 deg, admissible), camera looking along
    +y; for relook tests that need no rendering."""
    from pipeline.evaluation.world import View
    from pipeline.geometry import matrix_to_quat
    from pipeline.sim.layout import Layout

    lay = Layout.from_config(params.scene)
    centre = np.array([0.0, lay.setback, lay.table_z + 0.04])
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # looks along +y
    cam = np.concatenate([centre + [0.0, -0.45, 0.1], matrix_to_quat(R)])
    pts = (centre + np.random.default_rng(0).normal(0, 0.02, (300, 3)) - cam[:3]) @ R
    view = View(
        cam_pose=cam,
        depth=np.zeros((64, 64), np.float32),
        mask=np.pad(np.ones((30, 30), bool), 17),
        obj_points=pts.astype(np.float32),
        scene_points=np.zeros((0, 3), np.float32),
        table=(np.array([0.0, 0.0, 1.0]), 0.0),
        intrinsics=(50.0, 50.0, 32.0, 32.0),
    )
    return view, centre, lay


def predict_args(d: Path, checkpoint: Path) -> list[str]:
    """`mvp predict`'s arguments for a 48x64 observation of a box 0.45 m away, written to ``d``
    (depth.npy, mask.png), with ``checkpoint`` and a camera pose tilted 45 deg down."""
    from PIL import Image

    v, u = np.mgrid[0:48, 0:64]
    mask = (abs(u - 30) < 12) & (abs(v - 26) < 9)
    np.save(d / "depth.npy", np.where(mask, 0.45, 0.0))
    Image.fromarray(mask.astype(np.uint8) * 255).save(d / "mask.png")
    args = ["predict", "--depth", d / "depth.npy", "--mask", d / "mask.png"]
    args += ["--fx", 60, "--fy", 60, "--cx", 32, "--cy", 24, "--checkpoint", checkpoint]
    args += ["--cam-pose", 0.1, -0.4, 0.6, 0.9238795, -0.3826834, 0.0, 0.0]
    return list(map(str, args))
