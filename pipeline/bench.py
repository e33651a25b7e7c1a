"""The benchmark harness: what every script in ``benchmarks/`` (and the test factories) shares.

A benchmark is run from the repository root as ``python benchmarks/<name>.py`` (``make bench``
runs them all and keeps each one's last line).  Its contract:

* progress goes to stdout as it likes; the **last line is one JSON object** (:func:`emit`), the
  numbers the README quotes;
* params are read in ``main()`` (never at import), from ``params.yaml`` with optional
  ``--set section.key=value`` overrides validated like the file (:func:`load_bench_params`);
* ``--workers N`` maps to a :class:`ComputeConfig` the same way everywhere (:func:`compute_for`);
* synthetic objects are written with :func:`write_box` (OBJ text from :func:`box_obj`), the same
  writer ``tests/conftest.py`` uses for its meshes.

The package is installed editable (``make setup``), so benchmarks import ``pipeline`` directly.
Importing this module sets headless-GL defaults (``MUJOCO_GL``/``PYOPENGL_PLATFORM`` = egl) for
benchmarks that import ``mujoco`` after it, as ``make bench`` would.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

# A box's 8 corners are (sx hx, sy hy, sz hz) for sx, sy, sz in (-1, 1), x slowest (1-based
# OBJ indices 1..8); each face as a quad, counter-clockwise seen from outside.
BOX_QUADS = ((1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4))


def box_obj(half: Sequence[float], *, inward: bool = False) -> str:
    """A closed box centred on the origin as OBJ text: 8 vertices, 12 triangles.

    half:   (hx, hy, hz) half extents, in the units the mesh is read in (metres, or centimetres
            with ``objects.mesh_scale: 0.01``)
    inward: wind every face the other way (normals pointing in).  The tests' meshes were made
            so and their stored artifacts depend on the exact text: keep it for them only.
    """
    hx, hy, hz = (float(h) for h in half)
    v = [(sx * hx, sy * hy, sz * hz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    lines = [f"v {x} {y} {z}" for x, y, z in v]
    for a, b, c, d in BOX_QUADS:
        if inward:
            b, d = d, b
        lines += [f"f {a} {b} {c}", f"f {a} {c} {d}"]
    return "\n".join(lines) + "\n"


def write_box(folder: Path | str, half: Sequence[float], name: str = "box.obj") -> Path:
    """Write :func:`box_obj` (outward faces) to ``folder/name``; return the path."""
    path = Path(folder) / name
    path.write_text(box_obj(half))
    return path


def compute_for(workers: int) -> Any:
    """``--workers N`` -> the compute section: N > 1 a local dask cluster of N processes, else
    the synchronous scheduler in this process (timings without inter-process overhead)."""
    from pipeline.config import ComputeConfig

    if workers < 1:
        raise SystemExit(f"--workers {workers}: give 1 or more")
    return ComputeConfig(scheduler="local" if workers > 1 else "synchronous", workers=workers)


def with_overrides(params: Any, sets: Iterable[str]) -> Any:
    """``section.key=value`` overrides (values parsed as YAML), validated like params.yaml."""
    import yaml

    from pipeline.config import parse_params

    raw = params.model_dump(mode="json")
    for item in sets:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        if section not in raw or not isinstance(raw[section], dict) or not name or not value:
            raise SystemExit(f"--set {item}: use section.key=value with a params.yaml section")
        raw[section][name] = yaml.safe_load(value)
    return parse_params(raw, "command line")


def load_bench_params(path: Path | str = "params.yaml", sets: Iterable[str] = ()) -> Any:
    """The params a benchmark runs at: ``path`` (the repo's defaults) plus ``--set`` overrides."""
    from pipeline.config import load_params

    return with_overrides(load_params(path), sets)


def parser(
    doc: str | None, workers: int | None = None, *, sets: bool = True
) -> argparse.ArgumentParser:
    """An argument parser with the shared options: ``--set`` unless the benchmark reads no
    params (``sets=False``; it then takes only ``--help``), ``--workers`` when it runs stage
    code on a scheduler (``workers`` = its default)."""
    ap = argparse.ArgumentParser(description=(doc or "").strip().split("\n")[0])
    if not sets:
        return ap
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a params.yaml value (repeatable)",
    )
    if workers is not None:
        ap.add_argument(
            "--workers", type=int, default=workers, help="dask workers (1 = in process)"
        )
    return ap


def plate_observation(params: Any) -> tuple[Any, Any, tuple[float, float, float, float]]:
    """A camera-resolution (mask (H, W) bool, depth (H, W) m, (fx, fy, cx, cy)) of a tilted
    plate 45 cm before the camera: an observation for benchmarks without a renderer."""
    import numpy as np

    cam = params.camera
    h, w = cam.height, cam.width
    f = 0.5 * h / np.tan(np.radians(cam.fovy_deg) / 2)
    v, u = np.mgrid[0:h, 0:w]
    mask = (abs(u - w / 2) < w / 10) & (abs(v - h / 2) < h / 6)
    depth = np.where(mask, 0.45 + 0.001 * (u - w / 2), 0.0)
    return mask, depth, (f, f, w / 2, h / 2)


def emit(result: dict[str, Any]) -> None:
    """Print the benchmark's result as the last stdout line: one JSON object."""
    print(json.dumps(result), flush=True)


def same_grasps(a: Sequence[Any], b: Sequence[Any]) -> bool:
    """Two runs' lists of :class:`pipeline.grasps.types.Grasps` are equal, bit for bit."""
    import numpy as np

    return all(
        np.array_equal(x.poses, y.poses)
        and np.array_equal(x.widths, y.widths)
        and np.array_equal(x.scores, y.scores)
        for x, y in zip(a, b, strict=True)
    )
