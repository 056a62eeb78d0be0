"""Every topic slim records: names, message types, QoS, rates and producers, in one table.

Plain-Python runs and the ROS nodes use these names, so a bag from either looks the same to
``slim replay`` and ``slim analyze``. ``msgs_schemas/TOPICS.md`` is generated from this table
(``python -m slim_core.recording.schemas --write``) and a test keeps the two in sync.
"""

from __future__ import annotations

from dataclasses import dataclass

JOINT_STATES = "/joint_states"
EE_POSE = "/slim/ee_pose"
OBJECT_POSE = "/slim/object_pose"
OBJECT_POSES = "/slim/object_poses"
OBSERVATION = "/slim/observation"
SKILL = "/slim/skill"
ARM_COMMAND = "/slim/arm_command"
SAFETY = "/slim/safety"
REWARDS = "/slim/rewards"
GOAL = "/slim/goal"
WAYPOINTS = "/slim/waypoints"
CLOCK = "/clock"
# Topics only the live ROS graph has (slim_core.runtime.topics wires them); the recorder node
# records them all.
# The executor's command before the safety monitor has seen it; only the monitor subscribes.
ARM_COMMAND_REQUEST = "/slim/arm_command_request"
# The standard ROS health topic; the Rerun view shows its warnings and errors (rejected
# commands, safety holds) as events.
DIAGNOSTICS = "/diagnostics"
# std_msgs/Int64 seed; negative = continue the world's own random stream.
RESET = "/slim/reset"
# std_msgs/Int64: the simulator's episode counter, so every world reset is visible, the world's
# own (time limit, a cube off the table) as much as a commanded one.
EPISODE = "/slim/episode"
# The goal layer (waypoint_planner -> hrl_controller): a target arrangement of several cubes,
# the cube the skills act on, and each node's state (diagnostic_msgs, like /slim/safety).
ARRANGEMENT = "/slim/arrangement"
ACTIVE_CUBE = "/slim/active_cube"
PLANNER_STATUS = "/slim/planner_status"
PLAN = "/slim/plan"
CONTROLLER_STATUS = "/slim/controller_status"

WORLD_FRAME = "world"


@dataclass(frozen=True)
class Qos:
    """The QoS a topic is offered with (the subset slim uses; the rest are ROS defaults)."""

    reliability: str = "reliable"  # "reliable" | "best_effort"
    durability: str = "volatile"  # "volatile" | "transient_local"
    depth: int = 10


@dataclass(frozen=True)
class Topic:
    name: str
    msgtype: str  # ROS 2 type name, e.g. "sensor_msgs/msg/JointState"
    qos: Qos
    rate: str  # human-readable, for the table
    producer: str  # who publishes it on the ROS graph; in plain-Python runs WorldRecorder writes every topic of TOPICS it has data for
    description: str


_STREAM = Qos()
# Inputs a user sends (goals, paths, arrangements): ROS's default QoS, the one `ros2 topic pub`
# offers, so every publisher matches the nodes' subscriptions; senders wait for the match.
_INPUT = Qos()
# Arm commands need a header (stamp, frame): axes[6] = normalized delta pose in [-1, 1],
# buttons = [gripper], 1 closes (slim_core.recording.messages.arm_command).
COMMAND_TYPE = "sensor_msgs/msg/Joy"

TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic(JOINT_STATES, "sensor_msgs/msg/JointState", _STREAM, "control rate (20 Hz)", "panda_sim",
              "9 Panda joints (7 arm + 2 fingers): position, velocity"),
        Topic(EE_POSE, "geometry_msgs/msg/PoseStamped", _STREAM, "control rate", "panda_sim",
              "tool centre point pose, world frame"),
        Topic(OBJECT_POSE, "geometry_msgs/msg/PoseStamped", _STREAM, "control rate", "panda_sim",
              "pose of the active cube, world frame"),
        Topic(OBJECT_POSES, "geometry_msgs/msg/PoseArray", _STREAM, "control rate", "panda_sim",
              "poses of all cubes (several-cube worlds)"),
        Topic(OBSERVATION, "sensor_msgs/msg/JointState", _STREAM, "control rate", "panda_sim",
              "42-D observation s, stamped with the time of the state: name = the slim_core.layout.OBS "
              "element names (joint_pos[0] ... ee_angvel[2]), position = the values; from panda_sim "
              "followed by the gripper state the safety monitor's twin starts from (GRIPPER_STATE: "
              "finger_pos[0..1], finger_vel[0..1], finger_setpoint[0]) and, in a world of several cubes, every "
              "cube's CUBE_STATE (cube0/object_pos[0] ... cube{C-1}/object_angvel[2]), from which the lockstep "
              "nodes observe a state with the cube the planner's verdict names"),
        Topic(SKILL, "std_msgs/msg/Float64MultiArray", _INPUT, "on change", "hrl_controller / user / demo",
              "6-D skill vector z; an empty one stops the executor (the arm holds)"),
        Topic(ARM_COMMAND, COMMAND_TYPE, _STREAM, "control rate", "safety_monitor",
              "action a: axes = 6-D normalized arm delta (arm_pos, arm_rot), buttons = [gripper 1 closes]"),
        Topic(SAFETY, "diagnostic_msgs/msg/DiagnosticArray", _STREAM, "control rate", "safety_monitor",
              "safety indicator I(s) and one key per constraint"),
        Topic(REWARDS, "std_msgs/msg/Float64MultiArray", _STREAM, "control rate", "WorldRecorder (plain-Python runs only)",
              "reward components, one labelled layout dim each"),
        Topic(GOAL, "geometry_msgs/msg/PoseStamped", _INPUT, "on change", "waypoint_planner / user",
              "the cube's current goal, frame world: position (and orientation, for orientation matching)"),
        Topic(WAYPOINTS, "nav_msgs/msg/Path", _INPUT, "once per trajectory", "user",
              "the cube's waypoints in order, frame world; an empty Path cancels and holds the arm"),
        Topic(CLOCK, "rosgraph_msgs/msg/Clock", Qos(reliability="best_effort", depth=1), "control rate",
              "panda_sim", "simulation time"),
    )
}

# The live graph's own topics (not written by plain-Python runs); their schemas ship too.
RUNTIME_TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic(ARM_COMMAND_REQUEST, COMMAND_TYPE, _STREAM, "per observation", "skill_executor",
              "requested command: axes = 6-D normalized arm delta, buttons = [gripper 1 closes]"),
        Topic(DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", _STREAM, "on event", "every node",
              "rejected input (the reason), command-timeout holds"),
        Topic(RESET, "std_msgs/msg/Int64", _STREAM, "on demand", "user",
              "reset the world with this seed (-1: next seed of its stream)"),
        # Transient local, depth 1: a node that joins late still learns the current episode.
        Topic(EPISODE, "std_msgs/msg/Int64", Qos(durability="transient_local", depth=1), "on start and after each reset",
              "panda_sim", "episodes since the simulator started: 0, then +1 at every reset (its own: time limit, "
              "a cube off the table; or /slim/reset), published before the new episode's first state"),
        Topic(ARRANGEMENT, "geometry_msgs/msg/PoseArray", _INPUT, "on demand", "user",
              "target arrangement, frame world: one slot per cube, bottom-up; the planner assigns the cubes"),
        Topic(ACTIVE_CUBE, "std_msgs/msg/Int64", _INPUT, "on change", "waypoint_planner / user",
              "index of the cube the skills act on (the observation's object)"),
        Topic(PLAN, "nav_msgs/msg/Path", _STREAM, "once per plan", "waypoint_planner",
              "the plan the planner accepted, point by point (for an arrangement: every cube's path, in order)"),
        Topic(PLANNER_STATUS, "diagnostic_msgs/msg/DiagnosticArray", _STREAM, "control rate", "waypoint_planner",
              "state (idle, active, reached, failed), current waypoint, points reached, missed points, max distance, "
              "goals published and the current goal (goal), the point and cube judged (pursued, pursued_cube) and "
              "the next step's cube (active_cube); stamped with the cube poses judged, sent again when the same "
              "poses come again (a lockstep world that still waits)"),
        Topic(CONTROLLER_STATUS, "diagnostic_msgs/msg/DiagnosticArray", _STREAM, "control rate", "hrl_controller",
              "state (idle, active, reached, failed), distance to the goal, current skill z, skills published "
              "(lockstep: and the cube it observed the state with, active_cube; sent again on a repeated planner "
              "verdict); stamped with the observation answered"),
    )
}
MSGTYPES: tuple[str, ...] = tuple(sorted({t.msgtype for t in (*TOPICS.values(), *RUNTIME_TOPICS.values())}))


def topic(name: str) -> Topic:
    """The table entry of ``name`` (recorded by every run, or only by the live graph); a clear error for an unknown topic."""
    found = TOPICS.get(name) or RUNTIME_TOPICS.get(name)
    if found is None:
        raise ValueError(f"unknown topic {name!r}; slim records {', '.join([*TOPICS, *RUNTIME_TOPICS])}")
    return found
