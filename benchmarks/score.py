"""Scoring speed vs rendering speed per view (issue 3): ``python benchmarks/score.py``.

Renders a box on a table with a bare ``mujoco.Renderer`` at 1280x720 (depth + segmentation),
back-projects the box pixels to a 2048-point cloud and the table to a scene cloud, then times
the default ``grasp`` quality with 5 repeats on it.  Last stdout line: JSON with ``views_per_s``
(scoring) and ``score_over_render`` (scoring time / rendering time per view; target <= 1).
"""

from __future__ import annotations

import os

# One BLAS/OpenMP thread, as in a score-stage dask worker: the libraries read these when numpy
# (and mujoco) load them, so they precede every other import (hence the E402 exemptions).
os.environ.setdefault("MUJOCO_GL", "egl")
for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import time  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from pipeline import bench  # noqa: E402
from pipeline.config import ScoringConfig  # noqa: E402
from pipeline.grasps import antipodal  # noqa: E402
from pipeline.quality import StoredView  # noqa: E402
from pipeline.quality.grasp import grasp_quality  # noqa: E402

W, H, FOVY = 1280, 720, 42.0
SCENE = f"""
<mujoco><visual><global offwidth="{W}" offheight="{H}"/></visual><worldbody>
  <geom name="table" type="plane" size="1 1 0.1"/>
  <body name="obj" pos="0 0 0.03" euler="0 0 25"><geom type="box" size="0.02 0.035 0.03"/></body>
  <camera name="cam" pos="0 -0.45 0.2" xyaxes="1 0 0 0 0.4 0.92" fovy="{FOVY}"/>
</worldbody></mujoco>"""


def render_once(r: mujoco.Renderer, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    r.update_scene(data, camera="cam")
    r.enable_depth_rendering()
    depth = r.render().copy()
    r.disable_depth_rendering()
    r.enable_segmentation_rendering()
    seg = r.render()[..., 0].copy()
    r.disable_segmentation_rendering()
    return depth, seg


def main(n_render: int = 10, n_score: int = 10) -> dict:
    model = mujoco.MjModel.from_xml_string(SCENE)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    r = mujoco.Renderer(model, H, W)
    depth, seg = render_once(r, data)
    t = time.perf_counter()
    for _ in range(n_render):
        depth, seg = render_once(r, data)
    render_s = (time.perf_counter() - t) / n_render

    f = 0.5 * H / np.tan(np.radians(FOVY) / 2)
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    pts = np.stack([(u - W / 2 + 0.5) / f * z, (v - H / 2 + 0.5) / f * z, z], 1).astype(np.float32)
    box_id = 1  # geom ids: 0 = table plane, 1 = the box
    is_obj = seg[v, u] == box_id
    rng = np.random.default_rng(0)
    obj = pts[is_obj][rng.choice(int(is_obj.sum()), 2048, replace=False)]
    table = pts[~is_obj & (z < 1.0)]
    scene = table[rng.choice(len(table), 2048, replace=False)]
    cfg = ScoringConfig(repeats=5)
    view = StoredView("bench", 0, obj, scene, np.array([0, 0, 0, 1.0, 0, 0, 0]), {})
    grasp_quality(view, np.random.default_rng(1), cfg)
    t = time.perf_counter()
    for i in range(n_score):
        s = grasp_quality(view, np.random.default_rng(i), cfg)
    score_s = (time.perf_counter() - t) / n_score
    obs = antipodal.prepare(obj, scene)
    t = time.perf_counter()
    for i in range(n_score):
        antipodal.detect_observation(obs, np.random.default_rng(i), cfg)
    detect_s = (time.perf_counter() - t) / n_score
    return {
        "resolution": [W, H],
        "repeats": cfg.repeats,
        "render_ms": round(render_s * 1e3, 2),
        "score_ms": round(score_s * 1e3, 2),
        "detect_ms": round(detect_s * 1e3, 2),
        "view_score": round(float(s.mean()), 4),
        "views_per_s": round(1.0 / score_s, 2),
        "score_over_render": round(score_s / render_s, 3),
    }


if __name__ == "__main__":
    bench.parser(__doc__, sets=False).parse_args()  # --help; no options
    bench.emit(main())
