"""The MJCF scene: a Franka Panda with the Franka Hand on a table, and 5 cm cubes.

Written for slim from the published specification in ``shared/notes/panda-facts.md``:

* kinematics: Franka's modified (Craig) DH table. Each link body is placed relative to
  its parent by ``RotX(alpha) * TransX(a) * TransZ(d)`` and its hinge turns about the
  body's local z axis, so the joint angles of the model are the DH angles ``q_i``;
* limits: joint position ranges, velocity limits (used by the safety indicator) and
  torque limits (actuator control ranges);
* masses: the identified link masses. Inertias come from the collision primitives
  (MuJoCo computes them from each geom's shape and the mass we give it), a documented
  approximation: the true links are hollow castings, so these inertias are a little
  low, which the operational space controller does not mind because it reads the
  model's own mass matrix.

Collision geometry is primitives only (capsules along each link, boxes for the hand
and finger pads) because MuJoCo collides primitives several times faster than meshes.
Gravity is compensated natively with the ``gravcomp`` body attribute.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

# Modified DH rows (a, d, alpha) of joints 1..7 and the flange, from the Franka specification.
DH_TABLE: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
    (0.0, 0.107, 0.0),  # flange (fixed)
)
JOINT_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
JOINT_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
JOINT_VEL_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
JOINT_TORQUE_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
LINK_MASSES = (4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74)  # links 1..7 (kg)
HAND_MASS = 0.73
HAND_YAW = -np.pi / 4  # hand mounted on the flange, rotated -pi/4 about its z axis
TCP_OFFSET = 0.1034  # tool centre point along the flange z axis (m)
FINGER_STROKE = 0.04  # per finger (m)
FINGER_SPEED = 0.05  # per finger (m/s)
FINGER_FORCE = 70.0  # the Panda Hand's continuous force (N): the finger servos' force range
FINGER_KP = 1500.0  # finger servo stiffness (N/m)
# Closing drives each finger's servo set-point to 0 (closed). A finger stopped by an object at
# opening q presses with FINGER_KP * q, not FINGER_FORCE: 1500 N/m x 0.025 m = 37.5 N on the
# 5 cm cube (about 34 N measured, the pads sinking 2 mm into it). The 70 N range would bind
# only beyond q = 70 / 1500 = 47 mm, outside the 40 mm stroke, so it never does.
READY_POSE = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
ROBOT_BODIES = tuple(f"panda_link{i}" for i in range(8)) + (
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
)

CUBE_HALF = 0.025  # 5 cm cube
CUBE_MASS = 0.1
TABLE_TOP = 0.0  # the robot base stands on the table top, z = 0
TABLE_HALF = (0.6, 0.75, 0.025)
TABLE_CENTER_XY = (0.4, 0.0)
TCP_SITE = "tcp"
SELF_COLLISION_SENSOR = "self_collision"

# Link capsule radii (m), base to wrist: a little fatter than the castings' narrowest parts.
LINK_RADII = (0.06, 0.06, 0.06, 0.055, 0.055, 0.05, 0.045, 0.04)
LINK0_MASS = 2.8  # the base casting; fixed to the table, so only its shape matters


@dataclass(frozen=True)
class SceneSpec:
    """What the scene contains; everything else is fixed by the Panda's specification."""

    n_cubes: int = 1
    physics_dt: float = 0.002

    def __post_init__(self) -> None:
        if not 1 <= self.n_cubes <= 8:
            raise ValueError(f"n_cubes must be in 1..8, got {self.n_cubes}")
        if not 1e-4 <= self.physics_dt <= 0.01:
            raise ValueError(f"physics_dt must be in [1e-4, 0.01] s, got {self.physics_dt}")


def _rotx_quat(alpha: float) -> str:
    return f"{np.cos(alpha / 2):.12g} {np.sin(alpha / 2):.12g} 0 0"


def _fmt(v) -> str:
    return " ".join(f"{x:.12g}" for x in v)


def _capsule_volume(radius: float, length: float) -> float:
    return np.pi * radius**2 * length + 4.0 / 3.0 * np.pi * radius**3


def _link_segments(next_row: tuple[float, float, float]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Segments from a body's origin to the next joint's origin, following the DH offsets.

    The next origin is ``RotX(alpha) (a, 0, d)``: first along x by ``a``, then along the
    next joint's z axis by ``d``; one capsule per non-zero leg.
    """
    a, d, alpha = next_row
    corner = np.array([a, 0.0, 0.0])
    end = np.array([a, -d * np.sin(alpha), d * np.cos(alpha)])
    segments = []
    if abs(a) > 1e-9:
        segments.append((np.zeros(3), corner))
    if abs(d) > 1e-9:
        segments.append((corner, end))
    return segments


def _link_geoms(index: int, mass: float, segments) -> str:
    radius = LINK_RADII[index]
    if not segments:  # the joint sits on the previous one: a sphere keeps the mass physical
        return f'<geom name="link{index}_c0" type="sphere" size="{radius}" mass="{mass:.6g}"/>'
    volumes = [_capsule_volume(radius, np.linalg.norm(b - a)) for a, b in segments]
    return "".join(
        f'<geom name="link{index}_c{k}" type="capsule" size="{radius}" '
        f'fromto="{_fmt(a)} {_fmt(b)}" mass="{mass * v / sum(volumes):.6g}"/>'
        for k, ((a, b), v) in enumerate(zip(segments, volumes))
    )


def _hand_xml() -> str:
    pad_half = (0.009, 0.0045, 0.011)
    finger_base = 0.0584  # finger roots below the hand's fingertip side
    pad_z = TCP_OFFSET - finger_base  # pads centred on the tool centre point
    fingers = []
    for name, joint, sign in (
        ("panda_leftfinger", FINGER_JOINTS[0], 1.0),
        ("panda_rightfinger", FINGER_JOINTS[1], -1.0),
    ):
        # At joint position q the pad's inner face is q from the hand's mid-plane.
        fingers.append(
            f'<body name="{name}" pos="0 0 {finger_base}" gravcomp="1">'
            f'<joint name="{joint}" type="slide" axis="0 {sign:g} 0" range="0 {FINGER_STROKE}" '
            f'damping="2" armature="0.05"/>'
            f'<geom name="{name}_body" type="box" size="0.01 0.006 0.02" '
            f'pos="0 {sign * 0.0105:.6g} 0.02" mass="0.012"/>'
            f'<geom name="{name}_pad" class="pad" type="box" size="{_fmt(pad_half)}" '
            f'pos="0 {sign * pad_half[1]:.6g} {pad_z:.6g}" mass="0.003"/>'
            "</body>"
        )
    return (
        f'<body name="panda_hand" pos="0 0 {DH_TABLE[7][1]}" '
        f'quat="{np.cos(HAND_YAW / 2):.12g} 0 0 {np.sin(HAND_YAW / 2):.12g}" gravcomp="1">'
        f'<geom name="hand_box" type="box" size="0.025 0.095 0.026" pos="0 0 0.03" '
        f'mass="{HAND_MASS - 0.03:.6g}"/>'
        f'<site name="{TCP_SITE}" pos="0 0 {TCP_OFFSET}" size="0.005"/>'
        + "".join(fingers)
        + "</body>"
    )


def _arm_xml() -> str:
    """Nested bodies link0 (base) .. link7 + hand, built from the DH table."""
    base_segments = _link_segments(DH_TABLE[0])
    xml = (
        '<body name="panda_link0" pos="0 0 0">'
        + _link_geoms(0, LINK0_MASS, base_segments)
    )
    closing = "</body>"
    for i in range(7):
        a, d, alpha = DH_TABLE[i]
        pos = (a, -d * np.sin(alpha), d * np.cos(alpha))
        segments = _link_segments(DH_TABLE[i + 1])
        xml += (
            f'<body name="panda_link{i + 1}" pos="{_fmt(pos)}" quat="{_rotx_quat(alpha)}" gravcomp="1">'
            f'<joint name="{ARM_JOINTS[i]}" class="arm" range="{JOINT_LOWER[i]} {JOINT_UPPER[i]}"/>'
            + _link_geoms(i + 1, LINK_MASSES[i], segments)
        )
        closing += "</body>"
    return xml + _hand_xml() + closing


def _self_collision_excludes() -> str:
    """Pairs of robot bodies that cannot touch through the chain's own geometry.

    Neighbours share a joint (MuJoCo already skips parent-child pairs); bodies two or
    three apart overlap around the shared joint housings at every configuration, so a
    contact between them is geometry, not a collision. The hand and its fingers are
    one rigid group with link7. Everything else (e.g. the hand against the base or the
    upper arm) is a real self-collision.
    """
    chain = list(ROBOT_BODIES[:9])  # link0..link7, hand
    pairs = {(chain[i], chain[j]) for i in range(len(chain)) for j in range(i + 1, min(i + 4, len(chain)))}
    for finger in ROBOT_BODIES[9:]:
        for other in ("panda_link6", "panda_link7", "panda_hand"):
            pairs.add((other, finger))
    pairs.add((ROBOT_BODIES[9], ROBOT_BODIES[10]))
    return "".join(f'<exclude body1="{a}" body2="{b}"/>' for a, b in sorted(pairs))


def scene_xml(spec: SceneSpec = SceneSpec()) -> str:
    """The MJCF text of the scene."""
    cubes = "".join(
        f'<body name="cube{k}" pos="{0.5 + 0.1 * k} 0 {CUBE_HALF}">'
        f'<freejoint name="cube{k}_joint"/>'
        f'<geom name="cube{k}_geom" class="cube" type="box" size="{CUBE_HALF} {CUBE_HALF} {CUBE_HALF}" '
        f'mass="{CUBE_MASS}" rgba="{0.85 - 0.25 * k:.2f} 0.35 {0.2 + 0.25 * k:.2f} 1"/>'
        "</body>"
        for k in range(spec.n_cubes)
    )
    actuators = "".join(
        f'<motor name="{j}_motor" joint="{j}" ctrlrange="{-t} {t}"/>'
        for j, t in zip(ARM_JOINTS, JOINT_TORQUE_MAX)
    ) + "".join(
        f'<position name="{j}_servo" joint="{j}" kp="{FINGER_KP:g}" kv="40" ctrlrange="0 {FINGER_STROKE}" '
        f'forcerange="{-FINGER_FORCE} {FINGER_FORCE}"/>'
        for j in FINGER_JOINTS
    )
    tx, ty = TABLE_CENTER_XY
    return f"""<mujoco model="slim_panda_tabletop">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{spec.physics_dt}" integrator="implicitfast" cone="pyramidal" solver="Newton"
          iterations="20" ls_iterations="8"/>
  <size memory="4M"/>
  <default>
    <joint damping="0.5" armature="0.1"/>
    <geom contype="1" conaffinity="1" condim="3" friction="1 0.005 0.0001" rgba="0.92 0.92 0.95 1"/>
    <default class="arm"><joint type="hinge" axis="0 0 1"/></default>
    <default class="pad"><geom condim="4" friction="1.5 0.01 0.001" solref="0.004 1" rgba="0.2 0.2 0.2 1"/></default>
    <default class="cube"><geom condim="4" friction="1 0.01 0.001"/></default>
  </default>
  <worldbody>
    <light pos="0.4 0 2" dir="0 0 -1" directional="true"/>
    <geom name="table" type="box" size="{_fmt(TABLE_HALF)}" pos="{tx} {ty} {TABLE_TOP - TABLE_HALF[2]}"
          rgba="0.55 0.42 0.3 1"/>
    {_arm_xml()}
    {cubes}
  </worldbody>
  <contact>{_self_collision_excludes()}</contact>
  <actuator>{actuators}</actuator>
</mujoco>
"""


def build_model(spec: SceneSpec = SceneSpec()) -> mujoco.MjModel:
    """Compile the scene with a self-collision sensor (``SELF_COLLISION_SENSOR``, sensordata[0]).

    The sensor is MuJoCo's contact sensor between the robot's subtree and itself, reporting
    whether any contact was found (1.0) or not (0.0); the exclude list already limits
    those contacts to real self-collisions.
    """
    scene = mujoco.MjSpec.from_string(scene_xml(spec))
    sensor = scene.add_sensor(
        name=SELF_COLLISION_SENSOR,
        type=mujoco.mjtSensor.mjSENS_CONTACT,
        objtype=mujoco.mjtObj.mjOBJ_XBODY,  # an xbody names its whole subtree
        objname=ROBOT_BODIES[0],
        reftype=mujoco.mjtObj.mjOBJ_XBODY,
        refname=ROBOT_BODIES[0],
    )
    # intprm = (fields reported as a bit set, reduction 0 = none, contacts reported)
    sensor.intprm = [1 << mujoco.mjtConDataField.mjCONDATA_FOUND.value, 0, 1]
    return scene.compile()


def dh_forward_kinematics(q: np.ndarray) -> np.ndarray:
    """Tool centre point pose (4x4) in the base frame from the DH table alone.

    An independent reference for the compiled model: no MuJoCo involved.
    """
    def craig(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
        ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
        return np.array(
            [
                [ct, -st, 0.0, a],
                [st * ca, ct * ca, -sa, -d * sa],
                [st * sa, ct * sa, ca, d * ca],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )

    pose = np.eye(4)
    for (a, d, alpha), theta in zip(DH_TABLE, list(q) + [0.0]):
        pose = pose @ craig(a, d, alpha, theta)
    hand = craig(0.0, TCP_OFFSET, 0.0, HAND_YAW)
    return pose @ hand
