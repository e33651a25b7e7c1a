"""Physical grasp execution: a floating Franka-Hand-sized parallel-jaw gripper in MuJoCo.

The hand is a free body ``mvp_hand`` welded (soft equality constraint) to a mocap body
``mvp_hand_target``; moving the mocap along waypoints drags the hand smoothly.  Its palm and two
fingers are boxes of exactly :func:`pipeline.grasps.gripper.hand_boxes` dimensions, and the hand
body frame *is* the grasp frame of ``gripper.py`` (origin mid-pads, x closing, z approach).  Each
finger is a slide joint driven by a position actuator whose force is clamped to
``evaluate.grip_force_n`` (default 20 N, docs/findings.md: 8 N let objects be squeezed out), so the
squeeze on an object is bounded and known.  The object moves only through contact: no weld,
mocap or attachment touches it.

Procedure 1 (paper §IV, ``GraspExecution``) for one candidate, :func:`execute_grasp`:
pre-grasp ``gripper.PREGRASP_OFFSET_M`` back along the approach axis (hand teleported there,
fingers open at the candidate width; any contact = ``pregrasp_collision``), approach to the grasp
pose (any hand contact with something other than the object = ``approach_contact``), close,
require both fingers on the object (else ``no_contact``), lift ``evaluate.lift_m`` along world +z,
hold ~1 s; success = object raised >= ``LIFT_TOLERANCE`` x lift with both fingers still on it
(else ``dropped``).  The caller restores the scene with :func:`reset` between candidates.

Simulation is stepped in chunks (``mj_step(..., nstep=CHUNK_STEPS)``) with waypoints updated and
contacts read only at chunk ends, so Python adds little per step (``benchmarks/evaluate.py``).

The gripper's geoms sit in geom group 3, which MuJoCo's default visual options do not draw, so the
parked hand never shows up in rendered depth or segmentation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import mujoco
import numba
import numpy as np

from pipeline.config import EvaluateConfig
from pipeline.errors import MvpError
from pipeline.geometry import matrix_to_quat
from pipeline.grasps import gripper
from pipeline.sim import names

# ---- names (one place, STYLE.md #5) ------------------------------------------------------------
HAND_BODY: Final = "mvp_hand"
HAND_MOCAP: Final = "mvp_hand_target"
HAND_WELD: Final = "mvp_hand_weld"
PALM_GEOM: Final = "mvp_palm"
FINGER_BODIES: Final = ("mvp_finger_a", "mvp_finger_b")
FINGER_GEOMS: Final = ("mvp_finger_a_pad", "mvp_finger_b_pad")
FINGER_JOINTS: Final = ("mvp_finger_a_slide", "mvp_finger_b_slide")
FINGER_ACTUATORS: Final = ("mvp_finger_a_act", "mvp_finger_b_act")

# ---- physical constants -------------------------------------------------------------------------
PARK_POS: Final = (0.0, 0.0, 3.0)  # metres, world: far above any scene (stat.extent is pinned)
GEOM_GROUP: Final = 3  # not drawn by default mjvOption (groups 0-2 visible)
HAND_MASS_KG: Final = 0.73  # Franka Hand
FINGER_MASS_KG: Final = 0.05
FINGER_KP: Final = 5000.0  # N/m: saturates the force clamp within 4 mm of error at 20 N
FINGER_KV: Final = 100.0  # N s/m: closing speed ~ grip force / kv = 0.2 m/s
# sliding, torsional, rolling (docs/findings.md: mu = 1)
FINGER_FRICTION: Final = (1.0, 0.01, 0.0001)
FINGER_CONDIM: Final = 4  # sliding + torsional friction; MuJoCo uses the max condim of a pair
# Stiff hand contacts: MuJoCo's default (0.02 s) let a 20 N pad sink ~1.5 cm into a 0.1 kg mesh
# hull, where the convex collider flipped the normal and the box slipped out (9 of 30 front
# grasps in benchmarks/evaluate.py; 0 of 30 at 0.005 s).  The hand's geoms outrank every scene
# geom (``priority``), so a hand contact takes the hand's solref, solimp, friction and condim
# whole.  MuJoCo 4.1 removed ``solmix``, which did the same by weighting the mix 1e6 : 1 (the
# friction and condim of a pair were the max of both, which for every scene geom here is the
# hand's: objects and walls use friction <= 1 and condim <= 4).
HAND_SOLREF: Final = (0.005, 1.0)  # s, damping ratio (>= 2 x timestep)
HAND_PRIORITY: Final = 1  # scene geoms keep MuJoCo's default 0
LIMIT_SOLREF: Final = (0.004, 1.0)  # s: 2 x timestep, the stiffest stable setting
WELD_SOLREF: Final = (0.01, 1.0)  # s, damping ratio: hand tracks the mocap within ~10 ms

# ---- motion schedule ---------------------------------------------------------------------------
CHUNK_STEPS: Final = 10  # mj_step calls between waypoint updates / contact reads
APPROACH_SPEED_M_S: Final = 0.2
LIFT_SPEED_M_S: Final = 0.2
APPROACH_FORCE_LIMIT_N: Final = 10.0  # hand-on-object normal force that stops the approach
DWELL_CHUNKS: Final = 5  # chunks at the grasp pose before closing (hand catches its target)
BLOCK_LAG_M: Final = 0.008  # hand this far behind its target while moving = pushing something
SETTLED_LAG_M: Final = 0.003  # ... and this far after the dwell
CLOSE_S: Final = 0.35  # fingers close 4 cm at ~0.2 m/s, then settle on the object
HOLD_S: Final = 1.0
LIFT_TOLERANCE: Final = 0.8  # success: raised >= 0.8 x lift_m (docs/findings.md prototype)
SETTLE_STEPS: Final = 300  # 0.6 s: a placed scene settles on the table before S0 is captured

REASONS: Final = ("success", "pregrasp_collision", "approach_contact", "no_contact", "dropped")


@dataclass(frozen=True)
class GraspResult:
    """Outcome of one physical grasp.

    success:       True iff reason == "success"
    reason:        one of :data:`REASONS`
    physics_steps: mj_step calls spent on this grasp (for steps/s in the benchmark)
    rise_m:        object body height at the end minus at the start, metres (world z)
    """

    success: bool
    reason: str
    physics_steps: int
    rise_m: float


# ---- building -----------------------------------------------------------------------------------
def configure_contacts(spec: mujoco.MjSpec) -> None:
    """Global solver options under which grasps hold (docs/findings.md: 'settings that worked').

    Elliptic friction cones, impratio 10 (stiffer friction than normal constraints, no creeping
    slip) and the implicitfast integrator (actuator damping integrated implicitly).
    """
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def _box_geom(body: mujoco.MjsBody, name: str, box: gripper.Box, rgba: tuple) -> None:
    g = body.add_geom()
    g.name = name
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.size = np.array(box.half, dtype=np.float64)
    g.pos = np.array(box.center, dtype=np.float64)
    g.group = GEOM_GROUP
    g.rgba = np.array(rgba, dtype=np.float64)
    g.condim = FINGER_CONDIM
    g.friction = np.array(FINGER_FRICTION)
    g.solref = np.array(HAND_SOLREF)
    g.priority = HAND_PRIORITY
    g.mass = 0.0  # inertia from the body's explicit mass below


def add_gripper(spec: mujoco.MjSpec, grip_force_n: float = 20.0) -> None:
    """Add the floating hand (bodies, joints, weld, actuators) to ``spec``, parked at PARK_POS.

    The hand body frame equals the grasp frame of :mod:`pipeline.grasps.gripper`.  Finger joint q
    is the half opening (metres, 0 = closed, MAX_OPENING_M / 2 = fully open).  Also applies
    :func:`configure_contacts`.  ``grip_force_n`` is the default force clamp per finger; the
    value in ``EvaluateConfig`` overrides it at execution time.
    """
    if not np.isfinite(grip_force_n) or grip_force_n <= 0:
        raise MvpError(f"grip_force_n={grip_force_n}: must be a positive force in newtons")
    if spec.worldbody.find_child(HAND_BODY) is not None:
        raise MvpError(f"add_gripper: the spec already has a body {HAND_BODY!r}; add it once")
    configure_contacts(spec)
    wb = spec.worldbody
    park = np.array(PARK_POS, dtype=np.float64)

    target = wb.add_body()
    target.name = HAND_MOCAP
    target.mocap = True
    target.pos = park

    hand = wb.add_body()
    hand.name = HAND_BODY
    hand.pos = park
    hand.gravcomp = 1.0  # the weld carries only contact loads, not the hand's weight
    hand.mass = HAND_MASS_KG
    hand.explicitinertial = True
    hand.inertia = np.array([3e-3, 3e-3, 2e-3])
    hand.add_freejoint()
    boxes = gripper.hand_boxes(0.0)  # closed: finger centres at +-FINGER_THICKNESS_M / 2
    _box_geom(hand, PALM_GEOM, boxes[2], (0.2, 0.2, 0.2, 1.0))

    half_max = gripper.MAX_OPENING_M / 2
    for k, sign in enumerate((-1.0, 1.0)):
        f = hand.add_body()
        f.name = FINGER_BODIES[k]
        f.pos = np.array(boxes[k].center, dtype=np.float64)
        f.gravcomp = 1.0
        f.mass = FINGER_MASS_KG
        f.explicitinertial = True
        f.inertia = np.array([2e-5, 2e-5, 1e-5])
        j = f.add_joint()
        j.name = FINGER_JOINTS[k]
        j.type = mujoco.mjtJoint.mjJNT_SLIDE
        j.axis = np.array([sign, 0.0, 0.0])  # q > 0 opens: finger moves away from the centre
        j.range = np.array([0.0, half_max])
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.armature = 0.01
        # stiff stroke limit: an object wider than the stroke must not pry the fingers open
        j.solref_limit = np.array(LIMIT_SOLREF)
        j.solimp_limit = np.array([0.99, 0.999, 0.001, 0.5, 2.0])
        centred = gripper.Box((0.0, 0.0, 0.0), boxes[k].half)
        _box_geom(f, FINGER_GEOMS[k], centred, (0.3, 0.3, 0.35, 1.0))

        a = spec.add_actuator()
        a.name = FINGER_ACTUATORS[k]
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.target = FINGER_JOINTS[k]
        a.set_to_position(kp=FINGER_KP, kv=FINGER_KV)
        a.ctrlrange = np.array([0.0, half_max])
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = np.array([-grip_force_n, grip_force_n])
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE

    ex = spec.add_exclude()
    ex.bodyname1 = FINGER_BODIES[0]
    ex.bodyname2 = FINGER_BODIES[1]

    eq = spec.add_equality()
    eq.name = HAND_WELD
    eq.type = mujoco.mjtEq.mjEQ_WELD
    eq.objtype = mujoco.mjtObj.mjOBJ_BODY
    eq.name1 = HAND_BODY
    eq.name2 = HAND_MOCAP
    data = np.zeros_like(np.asarray(eq.data))
    data[6] = 1.0  # relpose: identity (positions 3:6 zero, quaternion 6:10 = 1, 0, 0, 0)
    data[10] = 1.0  # torquescale
    eq.data = data
    eq.solref = np.array(WELD_SOLREF)


# ---- state --------------------------------------------------------------------------------------
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


def capture(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The full integration state S0 (time, qpos, qvel, act, warmstart, ctrl, mocap, ...)."""
    state = np.empty(mujoco.mj_stateSize(model, _STATE))
    mujoco.mj_getState(model, data, state, _STATE)
    return state


def reset(model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray) -> None:
    """Restore ``state`` from :func:`capture` exactly, then recompute derived quantities."""
    state = np.asarray(state, dtype=np.float64)
    n = mujoco.mj_stateSize(model, _STATE)
    if state.shape != (n,):
        raise MvpError(
            f"reset: state has shape {state.shape}, this model needs ({n},); "
            "capture it with physics.capture(model, data) on the same model"
        )
    mujoco.mj_setState(model, data, state, _STATE)
    mujoco.mj_forward(model, data)


def settle(model: mujoco.MjModel, data: mujoco.MjData, steps: int) -> float:
    """Step ``steps`` times (hand parked) so objects come to rest; return max |qvel| after."""
    if steps < 0:
        raise MvpError(f"settle: steps={steps} must be >= 0")
    if steps:
        mujoco.mj_step(model, data, nstep=int(steps))
    return float(np.abs(data.qvel).max()) if model.nv else 0.0


@dataclass(frozen=True)
class GraspScene:
    """A compiled scene with the gripper, settled, and its captured state S0.

    model, data: MuJoCo's; s0: :func:`capture` after :data:`SETTLE_STEPS` steps.  Built by
    :func:`build_scene`; the evaluation's world and the ``physics`` view quality
    (:mod:`pipeline.quality.physics`) both execute their grasps from here."""

    model: mujoco.MjModel
    data: mujoco.MjData
    s0: np.ndarray


def build_scene(scene, camera, placements, grip_force_n: float) -> GraspScene:
    """``placements`` (``pipeline.sim.scene.Placement``, the first the target) in ``scene``
    with the gripper added, compiled, settled for :data:`SETTLE_STEPS` steps and captured."""
    from pipeline.sim.scene import build_spec

    spec = build_spec(scene, camera, placements)
    add_gripper(spec, grip_force_n)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    settle(model, data, SETTLE_STEPS)
    return GraspScene(model, data, capture(model, data))


def execute_top(
    gs: GraspScene,
    T_cam: np.ndarray,
    poses: np.ndarray,
    widths: np.ndarray,
    top_n: int,
    cfg: EvaluateConfig,
    object_body: str = names.object_body(0),
    executor=None,
    reset_first: bool = True,
) -> list[tuple[bool, str]]:
    """Execute the first ``top_n`` of ``poses`` ((N, 4, 4), camera frame ``T_cam``, (4, 4)
    world <- camera) at ``widths``, each from S0 (restored before each when ``reset_first``);
    (success, reason) per grasp executed.  ``executor`` defaults to :func:`execute_grasp`."""
    executor = executor or execute_grasp
    out = []
    for k in range(min(int(top_n), len(poses))):
        if reset_first:
            reset(gs.model, gs.data, gs.s0)
        r = executor(gs.model, gs.data, T_cam @ poses[k], float(widths[k]), cfg, object_body)
        out.append((bool(r.success), str(r.reason)))
    return out


# ---- execution ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Handles:
    hand_qpos: int
    hand_dof: int
    mocap: int
    finger_qpos: tuple[int, int]
    finger_dof: tuple[int, int]
    actuators: tuple[int, int]
    finger_geoms: tuple[int, int]
    obj_body: int
    is_hand_geom: np.ndarray  # (ngeom,) bool
    is_obj_geom: np.ndarray  # (ngeom,) bool


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str, what: str) -> int:
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        raise MvpError(
            f"{what} {name!r} not in the model; build the spec with "
            "pipeline.grasps.physics.add_gripper(spec) (and name the object body correctly)"
        )
    return int(i)


def _handles(model: mujoco.MjModel, object_body: str) -> _Handles:
    B, J, A, G = (
        mujoco.mjtObj.mjOBJ_BODY,
        mujoco.mjtObj.mjOBJ_JOINT,
        mujoco.mjtObj.mjOBJ_ACTUATOR,
        mujoco.mjtObj.mjOBJ_GEOM,
    )
    hand = _id(model, B, HAND_BODY, "body")
    hand_jnt = int(model.body_jntadr[hand])
    fj = [_id(model, J, n, "joint") for n in FINGER_JOINTS]
    hand_bodies = [hand] + [_id(model, B, n, "body") for n in FINGER_BODIES]
    obj = _id(model, B, object_body, "object body")
    if obj in hand_bodies or obj == 0:
        raise MvpError(f"object_body={object_body!r} must name the object, not the hand/world")
    return _Handles(
        hand_qpos=int(model.jnt_qposadr[hand_jnt]),
        hand_dof=int(model.jnt_dofadr[hand_jnt]),
        mocap=int(model.body_mocapid[_id(model, B, HAND_MOCAP, "body")]),
        finger_qpos=tuple(int(model.jnt_qposadr[j]) for j in fj),
        finger_dof=tuple(int(model.jnt_dofadr[j]) for j in fj),
        actuators=tuple(_id(model, A, n, "actuator") for n in FINGER_ACTUATORS),
        finger_geoms=tuple(_id(model, G, n, "geom") for n in FINGER_GEOMS),
        obj_body=obj,
        is_hand_geom=np.isin(model.geom_bodyid, hand_bodies),
        is_obj_geom=model.geom_bodyid == obj,
    )


def _contacts(data: mujoco.MjData) -> np.ndarray:
    """(ncon, 2) geom ids of penetrating contacts (dist <= 0)."""
    n = data.ncon
    if n == 0:
        return np.zeros((0, 2), dtype=np.int64)
    c = data.contact
    return c.geom[:n][c.dist[:n] <= 0.0]


def _hand_hits_scene(h: _Handles, pairs: np.ndarray, allow_object: bool) -> bool:
    """Some contact in ``pairs`` joins a hand geom and a non-hand geom (other than an object
    geom when ``allow_object``).  The specification of :func:`_hits_scene_now`."""
    hand = h.is_hand_geom[pairs]  # (n, 2)
    other = pairs[:, ::-1]
    involved = hand.any(axis=1) & ~hand.all(axis=1)
    if allow_object:
        involved &= ~(h.is_obj_geom[other] & hand).any(axis=1)
    return bool(involved.any())


def _both_fingers_on_object(h: _Handles, pairs: np.ndarray) -> bool:
    """Both finger pads are in ``pairs`` with an object geom.  The specification of
    :func:`_both_fingers_now`."""
    obj = h.is_obj_geom[pairs]
    touching = set(pairs[obj[:, ::-1]].tolist())  # geoms paired with an object geom
    return h.finger_geoms[0] in touching and h.finger_geoms[1] in touching


_F6 = np.zeros(6)


def _hand_object_force(model: mujoco.MjModel, data: mujoco.MjData, h: _Handles) -> float:
    """Sum of normal contact forces (N) between hand geoms and object geoms (every contact,
    penetrating or not, in contact order)."""
    n = data.ncon
    if n == 0:
        return 0.0
    geom = data.contact.geom
    total = 0.0
    for i in _hand_object_contacts(geom, n, h.is_hand_geom, h.is_obj_geom):
        mujoco.mj_contactForce(model, data, int(i), _F6)
        total += float(_F6[0])
    return total


# The checks made at every chunk end, on MuJoCo's contact arrays as they are, with no numpy
# temporaries: a few microseconds a chunk instead of tens (benchmarks/evaluate.py's
# checks_numpy_over_compiled; docs/architecture.md, "Evaluation speed").  Each gives exactly
# the answer of the numpy specification above (tests/test_physics.py compares them at every
# chunk end of four grasps and on random contact sets).
def _hits_scene_now(data: mujoco.MjData, h: _Handles, allow_object: bool) -> bool:
    """:func:`_hand_hits_scene` of :func:`_contacts` (data)."""
    n = data.ncon
    if n == 0:
        return False
    c = data.contact
    return _hits_scene_kernel(c.geom, c.dist, n, h.is_hand_geom, h.is_obj_geom, allow_object)


def _both_fingers_now(data: mujoco.MjData, h: _Handles) -> bool:
    """:func:`_both_fingers_on_object` of :func:`_contacts` (data)."""
    n = data.ncon
    if n == 0:
        return False
    c = data.contact
    a, b = h.finger_geoms
    return _both_fingers_kernel(c.geom, c.dist, n, h.is_obj_geom, a, b)


@numba.njit(cache=True, nogil=True)
def _hits_scene_kernel(geom, dist, n, is_hand, is_obj, allow_object):  # pragma: no cover
    for i in range(n):
        if not dist[i] <= 0.0:
            continue
        a, b = geom[i, 0], geom[i, 1]
        ha, hb = is_hand[a], is_hand[b]
        if ha == hb:
            continue
        if allow_object and ((ha and is_obj[b]) or (hb and is_obj[a])):
            continue
        return True
    return False


@numba.njit(cache=True, nogil=True)
def _both_fingers_kernel(geom, dist, n, is_obj, finger_a, finger_b):  # pragma: no cover
    on_a = on_b = False
    for i in range(n):
        if not dist[i] <= 0.0:
            continue
        a, b = geom[i, 0], geom[i, 1]
        if is_obj[b]:
            on_a |= a == finger_a
            on_b |= a == finger_b
        if is_obj[a]:
            on_a |= b == finger_a
            on_b |= b == finger_b
    return on_a and on_b


@numba.njit(cache=True, nogil=True)
def _hand_object_contacts(geom, n, is_hand, is_obj):  # pragma: no cover
    out = []
    for i in range(n):
        a, b = geom[i, 0], geom[i, 1]
        if (is_hand[a] and is_obj[b]) or (is_hand[b] and is_obj[a]):
            out.append(i)
    return out


def _check_pose(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise MvpError(f"grasp_pose_world: expected a finite (4, 4) pose, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-5 or np.linalg.det(R) < 0:
        raise MvpError(
            "grasp_pose_world: the rotation block is not a proper rotation; re-orthonormalise "
            "it (x closing, z approach, y = z x x)"
        )
    return T


def execute_grasp(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    grasp_pose_world: np.ndarray,
    width: float,
    cfg: EvaluateConfig,
    object_body: str = names.object_body(0),
) -> GraspResult:
    """Run one grasp from the current state (call :func:`reset` first) and classify it.

    grasp_pose_world: (4, 4) grasp frame (gripper.py convention) in the world frame, metres.
    width:            finger opening during the approach, metres, in (0, MAX_OPENING_M]
                      (larger values are clipped to the stroke).
    cfg:              ``evaluate`` params: ``grip_force_n`` (per-finger force clamp, N; written into
                      ``model.actuator_forcerange``) and ``lift_m`` (metres).
    object_body:      name of the target object's body (free joint, moved only by contact).
    """
    T = _check_pose(grasp_pose_world)
    if not np.isfinite(width) or width <= 0:
        raise MvpError(f"width={width}: must be a positive opening in metres (<= 0.08)")
    h = _handles(model, object_body)
    half = min(float(width), gripper.MAX_OPENING_M) / 2
    for a in h.actuators:
        model.actuator_forcerange[a] = (-cfg.grip_force_n, cfg.grip_force_n)
    dt = model.opt.timestep
    chunk = CHUNK_STEPS
    steps = 0

    p_grasp = T[:3, 3]
    approach = T[:3, 2]
    p_pre = p_grasp - gripper.PREGRASP_OFFSET_M * approach
    quat = matrix_to_quat(T[:3, :3])
    z0 = 0.0  # set after the first mj_forward (xpos after mj_step lags qpos by one step)

    def result(reason: str) -> GraspResult:
        rise = float(data.xpos[h.obj_body, 2]) - z0
        return GraspResult(reason == "success", reason, steps, rise)

    # Pre-grasp: teleport hand + target there, fingers open at the candidate width.
    qa = h.hand_qpos
    data.qpos[qa : qa + 3] = p_pre
    data.qpos[qa + 3 : qa + 7] = quat
    data.qvel[h.hand_dof : h.hand_dof + 6] = 0.0
    data.mocap_pos[h.mocap] = p_pre
    data.mocap_quat[h.mocap] = quat
    for k in range(2):
        data.qpos[h.finger_qpos[k]] = half
        data.qvel[h.finger_dof[k]] = 0.0
        data.ctrl[h.actuators[k]] = half
    mujoco.mj_forward(model, data)
    z0 = float(data.xpos[h.obj_body, 2])
    if _hits_scene_now(data, h, allow_object=False):
        return result("pregrasp_collision")

    # Approach along +z of the grasp frame; touching the object is allowed, the scene is not.
    n_app = max(1, int(np.ceil(gripper.PREGRASP_OFFSET_M / APPROACH_SPEED_M_S / (dt * chunk))))
    # The weld is a spring of unbounded force: a hand that presses the object (into the table,
    # through soft contacts) or lags its target is blocked, where a real arm's collision detection
    # would stop it; both count as approach_contact.
    hand_pos = data.xpos[_hand_body_id(model)]
    for i in range(1, n_app + DWELL_CHUNKS + 1):
        data.mocap_pos[h.mocap] = p_pre + (min(i, n_app) / n_app) * (p_grasp - p_pre)
        mujoco.mj_step(model, data, nstep=chunk)
        steps += chunk
        if _hits_scene_now(data, h, allow_object=True):
            return result("approach_contact")
        if _hand_object_force(model, data, h) > APPROACH_FORCE_LIMIT_N:
            return result("approach_contact")
        d = hand_pos - data.mocap_pos[h.mocap]
        lag = math.sqrt(d.dot(d))  # np.linalg.norm's own arithmetic
        if lag > (BLOCK_LAG_M if i <= n_app else SETTLED_LAG_M):
            return result("approach_contact")

    # Close: position target 0 (fully closed), force clamped at grip_force_n.
    data.ctrl[h.actuators[0]] = 0.0
    data.ctrl[h.actuators[1]] = 0.0
    n_close = int(np.ceil(CLOSE_S / dt))
    mujoco.mj_step(model, data, nstep=n_close)
    steps += n_close
    if not _both_fingers_now(data, h):
        return result("no_contact")

    # Lift along world +z, then hold.
    up = np.array([0.0, 0.0, cfg.lift_m])
    p_top = p_grasp + up
    n_lift = max(1, int(np.ceil(cfg.lift_m / LIFT_SPEED_M_S / (dt * chunk))))
    for i in range(1, n_lift + 1):
        data.mocap_pos[h.mocap] = p_grasp + (i / n_lift) * up
        mujoco.mj_step(model, data, nstep=chunk)
        steps += chunk
    data.mocap_pos[h.mocap] = p_top
    n_hold = max(1, int(np.ceil(HOLD_S / (dt * chunk))))
    lost = 0
    for _ in range(n_hold):
        mujoco.mj_step(model, data, nstep=chunk)
        steps += chunk
        # two consecutive chunk ends without a two-finger grip = dropped (early exit)
        lost = 0 if _both_fingers_now(data, h) else lost + 1
        if lost >= 2:
            return result("dropped")
    rise = float(data.xpos[h.obj_body, 2]) - z0
    ok = rise >= LIFT_TOLERANCE * cfg.lift_m and _both_fingers_now(data, h)
    return result("success" if ok else "dropped")


def park(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Send the hand (and its mocap target) back to PARK_POS, fingers open, at rest."""
    h = _handles_hand_only(model)
    qa, park_pos = h[0], np.array(PARK_POS)
    data.qpos[qa : qa + 3] = park_pos
    data.qpos[qa + 3 : qa + 7] = (1.0, 0.0, 0.0, 0.0)
    data.qvel[h[1] : h[1] + 6] = 0.0
    data.mocap_pos[h[2]] = park_pos
    data.mocap_quat[h[2]] = (1.0, 0.0, 0.0, 0.0)
    mujoco.mj_forward(model, data)


def _hand_body_id(model: mujoco.MjModel) -> int:
    return _id(model, mujoco.mjtObj.mjOBJ_BODY, HAND_BODY, "body")


def _handles_hand_only(model: mujoco.MjModel) -> tuple[int, int, int]:
    B = mujoco.mjtObj.mjOBJ_BODY
    hand = _id(model, B, HAND_BODY, "body")
    j = int(model.body_jntadr[hand])
    mocap = int(model.body_mocapid[_id(model, B, HAND_MOCAP, "body")])
    return int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j]), mocap
