"""Physical grasp execution on a tiny inline scene: a table and one box with a free joint."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.config import EvaluateConfig
from pipeline.errors import MvpError
from pipeline.grasps import gripper, physics

TABLE_TOP = 0.40
OBJ = "obj_0"


def make_scene(
    half: tuple[float, float, float] = (0.025, 0.05, 0.025),
    mass: float = 0.1,
    yaw: float = 0.0,
    walls: bool = False,
) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """Table (top at z = 0.40 m) + a box resting on it (+ optional side wall) + the gripper."""
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    table = spec.worldbody.add_geom()
    table.name = "table"
    table.type = mujoco.mjtGeom.mjGEOM_BOX
    table.size = np.array([0.4, 0.4, 0.02])
    table.pos = np.array([0.0, 0.0, TABLE_TOP - 0.02])
    table.condim = 4
    if walls:
        wall = spec.worldbody.add_geom()
        wall.name = "wall_0"
        wall.type = mujoco.mjtGeom.mjGEOM_BOX
        # a low wall 2 cm beside the box, 4.5 cm tall (below the palm, which spans x +-0.10)
        wall.size = np.array([0.003, 0.15, 0.0225])
        wall.pos = np.array([0.046, 0.0, TABLE_TOP + 0.0225])
    body = spec.worldbody.add_body()
    body.name = OBJ
    body.pos = np.array([0.0, 0.0, TABLE_TOP + half[2]])
    body.quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    body.add_freejoint()
    g = body.add_geom()
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.size = np.array(half)
    g.mass = mass
    g.condim = 4
    physics.add_gripper(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    physics.settle(model, data, 200)
    return model, data


def top_down(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """Grasp frame approaching straight down (z = -world z), closing along world x rotated by yaw."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x, y, z)
    return T


CFG = EvaluateConfig()
GRASP_Z = TABLE_TOP + 0.03  # fingertips 5 mm above the table


def test_box_across_narrow_side_lifts():
    model, data = make_scene()
    r = physics.execute_grasp(model, data, top_down(0, 0, GRASP_Z), 0.07, CFG, OBJ)
    assert r.success and r.reason == "success"
    assert r.rise_m >= physics.LIFT_TOLERANCE * CFG.lift_m
    assert r.physics_steps > 0
    # force is bounded by evaluate.grip_force_n while holding
    f = data.actuator_force[[model.actuator(n).id for n in physics.FINGER_ACTUATORS]]
    assert np.all(np.abs(f) <= CFG.grip_force_n + 1e-6)
    assert np.all(np.abs(f) > 0.5 * CFG.grip_force_n)


def test_side_grasp_lifts_by_friction_only():
    model, data = make_scene()
    # approach horizontally along world +y onto the box's narrow (5 cm, x) side; the palm is
    # 6 cm tall (grasp y = world -z), so the grasp sits 3.5 cm up to keep it off the table
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    T[:3, 3] = (0.0, -0.03, TABLE_TOP + 0.035)
    r = physics.execute_grasp(model, data, T, 0.07, CFG, OBJ)
    assert r.success, r


def test_perturbed_grasps_lift_at_least_95_percent():
    rng = np.random.default_rng(7)
    wins = 0
    for _ in range(20):
        model, data = make_scene(yaw=rng.uniform(-0.1, 0.1), mass=rng.uniform(0.08, 0.12))
        dx, dy = rng.uniform(-0.005, 0.005), rng.uniform(-0.015, 0.015)
        dz, dyaw = rng.uniform(-0.003, 0.008), rng.uniform(-0.08, 0.08)
        T = top_down(dx, dy, GRASP_Z + dz, dyaw)
        wins += physics.execute_grasp(model, data, T, 0.07, CFG, OBJ).success
    assert wins >= 19


def test_box_wider_than_stroke_fails():
    model, data = make_scene(half=(0.045, 0.05, 0.025))  # 9 cm across the closing axis
    r = physics.execute_grasp(model, data, top_down(0, 0, GRASP_Z), 0.08, CFG, OBJ)
    assert not r.success
    assert r.rise_m < 0.01


def test_closing_on_nothing_is_no_contact():
    model, data = make_scene()
    r = physics.execute_grasp(model, data, top_down(0.2, 0.2, GRASP_Z), 0.07, CFG, OBJ)
    assert r.reason == "no_contact" and not r.success


def test_hand_hitting_the_table_on_the_way_in_fails():
    model, data = make_scene()
    low = TABLE_TOP + 0.01  # fingertips 15 mm below the table top
    r = physics.execute_grasp(model, data, top_down(0, 0, low), 0.07, CFG, OBJ)
    assert r.reason == "approach_contact" and not r.success


def test_hand_hitting_a_wall_on_the_way_in_fails():
    model, data = make_scene(walls=True)
    # finger B spans x = 0.035..0.047 and comes down onto the wall's top (x = 0.043..0.049)
    r = physics.execute_grasp(model, data, top_down(0, 0, GRASP_Z), 0.07, CFG, OBJ)
    assert r.reason == "approach_contact" and not r.success
    # the same grasp with a narrower opening clears the wall and lifts
    model, data = make_scene(walls=True)
    r = physics.execute_grasp(model, data, top_down(0, 0, GRASP_Z), 0.06, CFG, OBJ)
    assert r.success, r


def test_pregrasp_in_collision_is_reported():
    model, data = make_scene()
    # pre-grasp 10 cm back along an upward approach = fingers inside the table (z 0.36..0.40)
    T = np.eye(4)
    T[:3, 3] = (0.2, 0.2, TABLE_TOP + 0.06)
    r = physics.execute_grasp(model, data, T, 0.07, CFG, OBJ)
    assert r.reason == "pregrasp_collision" and r.physics_steps == 0


def test_success_criterion_needs_the_full_lift():
    model, data = make_scene()
    short = EvaluateConfig(lift_m=0.10)
    r = physics.execute_grasp(model, data, top_down(0, 0, GRASP_Z), 0.07, short, OBJ)
    assert r.success
    # a box too heavy for 2 x 20 N of friction (mu = 1) is dropped or never raised
    model, data = make_scene(mass=6.0)
    r = physics.execute_grasp(model, data, top_down(0, 0, GRASP_Z), 0.07, CFG, OBJ)
    assert not r.success and r.reason == "dropped"


def test_reset_restores_s0_exactly_and_replays_identically():
    model, data = make_scene()
    s0 = physics.capture(model, data)
    a = physics.execute_grasp(model, data, top_down(0, 0, GRASP_Z), 0.07, CFG, OBJ)
    after_a = physics.capture(model, data)
    assert not np.array_equal(after_a, s0)
    physics.reset(model, data, s0)
    np.testing.assert_array_equal(physics.capture(model, data), s0)
    b = physics.execute_grasp(model, data, top_down(0, 0, GRASP_Z), 0.07, CFG, OBJ)
    assert a == b
    np.testing.assert_array_equal(physics.capture(model, data), after_a)


def test_gripper_matches_hand_boxes_geometry():
    model, data = make_scene()
    hand = model.body(physics.HAND_BODY).id
    palm = model.geom(physics.PALM_GEOM)
    boxes = gripper.hand_boxes(0.0)
    np.testing.assert_allclose(palm.size, boxes[2].half)
    np.testing.assert_allclose(palm.pos, boxes[2].center)
    for k, name in enumerate(physics.FINGER_GEOMS):
        np.testing.assert_allclose(model.geom(name).size, boxes[k].half)
    # parked far away and invisible to the default render groups
    assert data.xpos[hand][2] > 2.0
    assert (model.geom_group[model.geom_bodyid >= hand] == physics.GEOM_GROUP).all()


def test_bad_inputs_raise_mvp_error():
    model, data = make_scene()
    with pytest.raises(MvpError, match="width"):
        physics.execute_grasp(model, data, top_down(0, 0, GRASP_Z), -0.01, CFG, OBJ)
    with pytest.raises(MvpError, match="grasp_pose_world"):
        physics.execute_grasp(model, data, np.eye(3), 0.05, CFG, OBJ)
    with pytest.raises(MvpError, match="object"):
        physics.execute_grasp(model, data, top_down(0, 0, GRASP_Z), 0.05, CFG, "nope")
    with pytest.raises(MvpError, match="state"):
        physics.reset(model, data, np.zeros(3))
    spec = mujoco.MjSpec()
    physics.add_gripper(spec)
    with pytest.raises(MvpError, match="once"):
        physics.add_gripper(spec)


def test_chunk_checks_match_numpy_specification(monkeypatch):
    """The compiled chunk-end checks give the numpy specification's answers at every chunk end
    of grasps that lift, hit a wall, hit the table and close on nothing, and on random contact
    sets (penetrating or not, object/hand on either side)."""
    seen = {"chunks": 0, "hits": 0, "both": 0}
    raw_step = mujoco.mj_step

    def check(model, data):
        h = physics._handles(model, OBJ)
        pairs = physics._contacts(data)
        for allow in (False, True):
            want = physics._hand_hits_scene(h, pairs, allow)
            assert physics._hits_scene_now(data, h, allow) == want
            seen["hits"] += want
        both = physics._both_fingers_on_object(h, pairs)
        assert physics._both_fingers_now(data, h) == both
        seen["both"] += both
        n = data.ncon
        g = data.contact.geom[:n]
        hit = (h.is_hand_geom[g] & h.is_obj_geom[g[:, ::-1]]).any(axis=1)
        assert list(
            physics._hand_object_contacts(data.contact.geom, n, h.is_hand_geom, h.is_obj_geom)
        ) == list(np.flatnonzero(hit))
        seen["chunks"] += 1

    def stepped(model, data, nstep=1):
        raw_step(model, data, nstep=nstep)
        check(model, data)

    monkeypatch.setattr(mujoco, "mj_step", stepped)
    for walls, z, width in (
        (False, GRASP_Z, 0.07),
        (True, GRASP_Z, 0.07),
        (False, TABLE_TOP + 0.01, 0.07),
        (False, GRASP_Z + 0.2, 0.07),
    ):
        model, data = make_scene(walls=walls)
        physics.execute_grasp(model, data, top_down(0, 0, z), width, CFG, OBJ)
    assert seen["chunks"] > 100 and seen["hits"] > 0 and seen["both"] > 0

    model, data = make_scene()
    h0 = physics._handles(model, OBJ)
    rng = np.random.default_rng(0)
    for _ in range(300):
        n = int(rng.integers(0, 12))
        geom = rng.integers(0, model.ngeom, (n, 2)).astype(np.int32)
        dist = rng.choice([-0.01, 0.0, 0.002, np.nan], n)
        h = dataclasses.replace(
            h0,
            is_hand_geom=rng.random(model.ngeom) < 0.4,
            is_obj_geom=rng.random(model.ngeom) < 0.3,
            finger_geoms=tuple(int(x) for x in rng.integers(0, model.ngeom, 2)),
        )
        pairs = geom[dist <= 0.0]
        for allow in (False, True):
            got = physics._hits_scene_kernel(geom, dist, n, h.is_hand_geom, h.is_obj_geom, allow)
            assert got == physics._hand_hits_scene(h, pairs, allow)
        got = physics._both_fingers_kernel(geom, dist, n, h.is_obj_geom, *h.finger_geoms)
        assert got == physics._both_fingers_on_object(h, pairs)
