"""Physics throughput of grasp execution vs a bare ``mj_step`` loop of the same model.

Run from the repo root: ``python benchmarks/evaluate.py``.  The scene is the real one
(``pipeline.sim.scene.build_spec``: table + cabinet compartment) holding a 5 x 10 x 5 cm, 0.1 kg
box, plus the gripper of ``pipeline.grasps.physics``.  It executes perturbed front and top-down
grasps (reset to S0 between them, as Procedure 1 does) and times them.  After a warm-up, ROUNDS
rounds each replay exactly the same steps (execution is deterministic) three times: with the
chunk-end checks as numpy, as compiled, and as compiled with the time inside ``mj_step`` summed.
The last gives the share of wall time that is physics, i.e. 1 - Python overhead, from one run
with one contact load; ``instrumented_over_plain`` shows what the timing itself costs.  For
reference it also times ``mj_step(..., nstep=n)`` from S0 (hand parked, box at rest: few
contacts) and from a holding state (box in the lifted hand).

physics_over_bare = time inside mj_step / wall time of the same run, median of the rounds
(= grasp steps/s / bare steps/s of the same steps; target >= 0.8).

checks_numpy_over_compiled = ms per grasp with the chunk-end checks as their numpy
specifications (``physics._hand_hits_scene`` / ``_both_fingers_on_object`` of ``_contacts``,
the hand-object contacts by fancy indexing) / ms per grasp with the compiled checks the
pipeline runs, ROUNDS rounds alternating, medians; both give the same reasons and steps.
The last stdout line is one JSON object.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from pipeline import bench
from pipeline.config import CameraConfig, EvaluateConfig, ObjectsConfig, SceneConfig
from pipeline.grasps import physics
from pipeline.sim import names
from pipeline.sim.catalog import make_object
from pipeline.sim.layout import Layout
from pipeline.sim.scene import Placement, build_spec

N_GRASPS = 60
ROUNDS = 5
BARE_STEPS = 20_000
HALF = np.array([0.025, 0.05, 0.025])  # box half extents, metres (narrow side along world x)


def box_object(tmp: Path):
    path = bench.write_box(tmp, HALF)
    cfg = ObjectsConfig(mass_range_kg=(0.1, 0.1))
    return make_object(path, "box.obj", 1.0, "similar", cfg)


def grasp_poses(centre: np.ndarray, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Alternating front (approach +y, into the compartment) and top-down grasps, perturbed."""
    out = []
    for i in range(n):
        T = np.eye(4)
        dx, dz, dyaw = rng.uniform(-0.004, 0.004), rng.uniform(-0.003, 0.003), rng.normal(0, 0.03)
        c, s = np.cos(dyaw), np.sin(dyaw)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        if i % 2 == 0:  # front: x closing, y = -world z (palm 6 cm tall), z = +world y
            R = np.column_stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
            p = centre + np.array([dx, -0.032, 0.01 + dz])  # palm 7 mm off the front face
        else:  # top-down
            R = np.diag([1.0, -1.0, -1.0])
            p = centre + np.array([dx, rng.uniform(-0.01, 0.01), 0.005 + dz])
        T[:3, :3], T[:3, 3] = Rz @ R, p
        out.append(T)
    return out


def numpy_checks():
    """Switch execute_grasp's chunk-end checks to their numpy specifications; returns the undo."""
    saved = physics._hits_scene_now, physics._both_fingers_now, physics._hand_object_contacts

    def hits(data, h, allow_object):
        return physics._hand_hits_scene(h, physics._contacts(data), allow_object)

    def both(data, h):
        return physics._both_fingers_on_object(h, physics._contacts(data))

    def contacts(geom, n, is_hand, is_obj):
        g = geom[:n]
        return np.flatnonzero((is_hand[g] & is_obj[g[:, ::-1]]).any(axis=1))

    physics._hits_scene_now, physics._both_fingers_now = hits, both
    physics._hand_object_contacts = contacts

    def undo() -> None:
        physics._hits_scene_now, physics._both_fingers_now, physics._hand_object_contacts = saved

    return undo


def bare_rate(model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray) -> float:
    physics.reset(model, data, state)
    mujoco.mj_step(model, data, nstep=200)  # warm caches
    t = time.perf_counter()
    mujoco.mj_step(model, data, nstep=BARE_STEPS)
    return BARE_STEPS / (time.perf_counter() - t)


def main() -> dict:
    scene, camera, cfg = SceneConfig(), CameraConfig(), EvaluateConfig()
    lay = Layout.from_config(scene)
    with tempfile.TemporaryDirectory() as tmp:
        obj = box_object(Path(tmp))
    centre = np.array([0.0, lay.setback, lay.table_z + HALF[2]])
    spec = build_spec(scene, camera, [Placement(obj, centre, np.array([1.0, 0, 0, 0]))])
    physics.add_gripper(spec, cfg.grip_force_n)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    physics.settle(model, data, 300)
    s0 = physics.capture(model, data)
    body = names.object_body(0)

    poses = grasp_poses(data.xpos[model.body(body).id].copy(), np.random.default_rng(0), N_GRASPS)

    def run_all() -> tuple[int, list[str], float]:
        steps, reasons, wall = 0, [], 0.0
        for T in poses:
            physics.reset(model, data, s0)
            t = time.perf_counter()
            r = physics.execute_grasp(model, data, T, 0.07, cfg, body)
            wall += time.perf_counter() - t
            steps += r.physics_steps
            reasons.append(r.reason)
        return steps, reasons, wall

    # the time spent inside mj_step, for the instrumented runs
    inner = [0.0]
    raw_step = mujoco.mj_step

    def timed_step(*args, **kwargs):
        t = time.perf_counter()
        raw_step(*args, **kwargs)
        inner[0] += time.perf_counter() - t

    steps, reasons, _ = run_all()  # warm-up (first calls, caches); fixes the steps to replay

    # ROUNDS rounds, each: numpy checks, compiled checks, compiled checks with mj_step timed.
    # Execution is deterministic, so all three replay the very same steps and contact load.
    walls: dict[str, list[float]] = {"numpy": [], "compiled": [], "instrumented": []}
    shares: list[float] = []
    inside: list[float] = []  # seconds inside mj_step, per instrumented run
    for _ in range(ROUNDS):
        undo = numpy_checks()
        try:
            steps_n, reasons_n, wall_n = run_all()
        finally:
            undo()
        steps_c, reasons_c, wall_c = run_all()
        inner[0] = 0.0
        mujoco.mj_step = timed_step
        try:
            steps_i, reasons_i, wall_i = run_all()
        finally:
            mujoco.mj_step = raw_step
        runs = {
            (steps_n, tuple(reasons_n)),
            (steps_c, tuple(reasons_c)),
            (steps_i, tuple(reasons_i)),
        }
        assert runs == {(steps, tuple(reasons))}, "runs differ: execution is not deterministic"
        walls["numpy"].append(wall_n)
        walls["compiled"].append(wall_c)
        walls["instrumented"].append(wall_i)
        shares.append(inner[0] / wall_i)  # the share of this run's wall time inside mj_step
        inside.append(inner[0])
    wall = statistics.median(walls["compiled"])
    ms_numpy = 1000 * statistics.median(walls["numpy"]) / N_GRASPS
    ms_compiled = 1000 * wall / N_GRASPS
    grasp_rate = steps / wall
    physics_share = statistics.median(shares)
    bare_same = steps / statistics.median(inside)  # the same steps, only their mj_step time

    # reference rates from two fixed states: S0 (hand parked) and holding (end of a success)
    physics.reset(model, data, s0)
    physics.execute_grasp(model, data, poses[1], 0.07, cfg, body)
    holding = physics.capture(model, data)
    bare_s0 = bare_rate(model, data, s0)
    bare_hold = bare_rate(model, data, holding)
    ok = sum(x == "success" for x in reasons)
    return {
        "grasps": N_GRASPS,
        "success_rate": ok / N_GRASPS,
        "reasons": {k: reasons.count(k) for k in sorted(set(reasons))},
        "ms_per_grasp": 1000 * wall / N_GRASPS,
        "grasps_per_s": N_GRASPS / wall,
        "steps_per_grasp": steps / N_GRASPS,
        "grasp_steps_per_s": grasp_rate,
        "bare_steps_per_s_s0": bare_s0,
        "bare_steps_per_s_holding": bare_hold,
        "bare_steps_per_s_same_steps": bare_same,
        "physics_over_bare": physics_share,
        "physics_share_per_round": shares,
        "instrumented_over_plain": statistics.median(walls["instrumented"]) / wall,
        "ms_per_grasp_numpy_checks": ms_numpy,
        "ms_per_grasp_compiled_checks": ms_compiled,
        "checks_numpy_over_compiled": ms_numpy / ms_compiled,
        "ngeom": int(model.ngeom),
        "timestep_s": float(model.opt.timestep),
    }


if __name__ == "__main__":
    bench.parser(__doc__, sets=False).parse_args()  # --help; no options
    bench.emit(main())
