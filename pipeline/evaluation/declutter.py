"""Decluttering (paper §V, Table VIII): piles of three objects cleared one grasp at a time.

Each round builds a pile of :data:`DECLUTTER_OBJECTS` objects; each object in turn is grasped
(top-1) from the initial view or after an MVPNet relook; a success parks the object away, two
consecutive failures give it up; GSR and DR per run.  Not run by ``mvp results``.
"""

from __future__ import annotations

import functools
import time

import numpy as np

from pipeline.evaluation.relook import estimated_centre, predict_view
from pipeline.evaluation.world import (
    DETECTORS,
    DetectFn,
    Job,
    World,
    _loaded_model,
    default_executor,
)
from pipeline.rng import Stream, item_rng

DECLUTTER_OBJECTS = 3
DECLUTTER_SPACING_M = 0.10  # x spacing of the pile's objects in the compartment
DECLUTTER_MAX_FAILS = 2  # consecutive failures on one object before it counts as failed
OBJECT_PARK = (3.0, -3.0, 3.0)  # where a removed object goes (weightless, far from the scene)


def _park_object(world: World, i: int, slot: int) -> None:
    """Take object ``i`` out of the scene: far away, weightless, at rest."""
    import mujoco

    m, d = world.model, world.data
    bid = m.body(world.body_name(i)).id
    qa = int(m.jnt_qposadr[m.body_jntadr[bid]])
    da = int(m.jnt_dofadr[m.body_jntadr[bid]])
    d.qpos[qa : qa + 3] = np.array(OBJECT_PARK) + np.array([0.3 * slot, 0.0, 0.0])
    d.qpos[qa + 3 : qa + 7] = (1.0, 0.0, 0.0, 0.0)
    d.qvel[da : da + 6] = 0.0
    m.body_gravcomp[bid] = 1.0
    mujoco.mj_forward(m, d)


def run_declutter(job: Job, round_: int, detector: DetectFn | None = None, executor=None) -> dict:
    """One declutter round, initial and optimized runs from the same S0: attempt logs + counts."""
    from pipeline.dataset.samples import initial_camera, object_pose
    from pipeline.grasps import physics
    from pipeline.metrics import declutter_counts
    from pipeline.sim.scene import Placement

    params = job.params
    detector = detector or DETECTORS[params.evaluate.detectors[0]]
    executor = executor or default_executor()
    rng = item_rng(params.seed, Stream.EVALUATE, "declutter", round_)
    cat = job.catalog()
    pool = sorted({i for g in job.groups.values() for i in g})
    picks = rng.choice(pool, size=DECLUTTER_OBJECTS, replace=len(pool) < DECLUTTER_OBJECTS)
    placements = []
    for slot, j in enumerate(picks):
        pose = object_pose(params, job.rest(int(j)), 1.0, cat[int(j)], rng)
        pose[0] += (slot - (DECLUTTER_OBJECTS - 1) / 2) * DECLUTTER_SPACING_M
        placements.append(Placement(cat[int(j)], pose[:3], pose[3:], 1.0))
    t_round = time.perf_counter()
    world = World(params, placements)
    gravcomp0 = world.model.body_gravcomp.copy()
    sub = functools.partial(item_rng, params.seed, Stream.EVALUATE, "declutter", round_)
    try:
        cam0 = initial_camera(world.centre(DECLUTTER_OBJECTS // 2), params, world.layout, rng)
        net = _loaded_model(job.checkpoint, params)
        out = {}
        for run in ("initial", "optimized"):
            world.reset()
            world.model.body_gravcomp[:] = gravcomp0
            log: list[tuple[str, bool]] = []
            for i in range(DECLUTTER_OBJECTS):
                fails = 0
                while fails < DECLUTTER_MAX_FAILS:
                    attempt = len(log)
                    view = world.observe(cam0, target=i, from_s0=False)
                    if run == "optimized":
                        seen_c = estimated_centre(view, params)
                        pose, _, _ = predict_view(
                            net,
                            view,
                            seen_c,
                            params,
                            world.layout,
                            sub(run, i, attempt),
                            world.pose(i),  # read only by the privileged ceiling
                        )
                        view = world.observe(pose, target=i, from_s0=False)
                    g = detector(view, sub("detect", run, i, attempt), params)
                    done = world.execute(view, g, 1, executor, target=i, reset=False)
                    ok = bool(done and done[0][0])
                    log.append((world.body_name(i), ok))
                    if ok:
                        _park_object(world, i, i)
                    else:
                        fails += 1
                    physics.park(world.model, world.data)
                    physics.settle(world.model, world.data, physics.SETTLE_STEPS // 2)
                    if ok:
                        break
            c = declutter_counts(log, DECLUTTER_OBJECTS)
            out[run] = {
                "attempts": c.attempts,
                "successes": c.successes,
                "objects": c.objects,
                "removed": c.removed,
            }
    finally:
        world.model.body_gravcomp[:] = gravcomp0
        world.close()
    out["round_s"] = time.perf_counter() - t_round
    return out
