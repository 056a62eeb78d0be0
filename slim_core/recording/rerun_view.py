"""The Rerun view of a run: 3-D scene, reward/safety/goal time series and an event log.

``RerunLogger`` takes a run topic by topic (joint positions, cube poses, skill, rewards,
safety, goal, waypoints) and logs it under fixed entity paths; ``replay`` feeds it a recorded
bag, so a live view and ``slim replay`` show the same thing. The Panda is drawn from the MuJoCo
model's own geoms, placed by forward kinematics of the recorded joint positions.

Entity paths:
  world/table, world/panda/<body>/<geom>   scene geometry (static; bodies move by transform)
  world/cubes/cube<k>                      cubes
  world/ee, world/trajectories/{ee,cube}/skill<k>   tool point and trajectories, one colour per skill
  world/goal, world/waypoints              current goal and the trajectory's waypoints (with the
                                           5 cm spheres within which a point counts as reached)
  rewards/<component>, safety/unsafe, safety/<constraint>, goal/distance   time series
  planner/state                            the waypoint planner's state (0 idle, 1 active,
                                           2 reached, 3 failed; ROS runs), its changes as events
  skill/z                                  the 6 skill coordinates
  events                                   text log: skill switches, unsafe states, goals reached,
                                           warnings and errors from /diagnostics (ROS runs)
"""

from __future__ import annotations

from collections.abc import Mapping
import sys
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from slim_core.recording import messages
from slim_core.recording import topics as T
from slim_core.recording.bag import BagReader
from slim_core.runtime.planner_loop import ACTIVE, FAILED, IDLE, REACHED

APP_ID = "slim"
REQUIRED_TOPICS = (T.JOINT_STATES, T.OBJECT_POSE)  # what a bag needs for the view
TIMELINE = "sim_time"
WAYPOINT_REACHED = 0.05  # m, the paper's success distance
PLANNER_STATES = (IDLE, ACTIVE, REACHED, FAILED)  # planner/state plots the index
# Distinct colours for consecutive skills (tab10).
PALETTE = np.array(
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
     [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]],
    dtype=np.uint8,
)
_FLUSH_TIMEOUT_S = 30.0  # an unreachable viewer must not hang the command
_STRIP_EVERY = 10  # re-log a growing trajectory strip every this many points (O(T^2 / 10) data)


def blueprint() -> rrb.Blueprint:
    """What the viewer opens on: the scene left, time series and events right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="scene"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/rewards", name="reward components"),
                rrb.TimeSeriesView(origin="/safety", name="safety: I(s) and constraints"),
                rrb.TimeSeriesView(origin="/goal", name="distance to goal"),
                rrb.TextLogView(origin="/events", name="events"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def open_recording(rrd: str | Path | None = None, *, spawn: bool = False, serve: bool = False,
                   bind: str = "127.0.0.1") -> rr.RecordingStream:
    """A recording stream that writes ``rrd`` and/or streams to a spawned or served viewer
    (served on ``bind``: this machine only unless told otherwise)."""
    rec = rr.RecordingStream(APP_ID)
    sinks: list = []
    if rrd is not None:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(rrd)))
    if spawn:
        # The viewer binary ships with rerun-sdk next to this Python (the venv need not be on PATH).
        beside = Path(sys.executable).with_name("rerun")
        try:  # start a viewer; the GrpcSink below streams to it
            rr.spawn(connect=False, recording=rec, executable_path=str(beside) if beside.exists() else None)
        except RuntimeError as error:
            raise ValueError(f"cannot start a Rerun viewer: {str(error).strip().splitlines()[0]}") from None
        sinks.append(rr.GrpcSink())
    if serve:
        sinks.append(rr.GrpcServerSink(bind_ip=bind))
    rec.set_sinks(*sinks, default_blueprint=blueprint())
    return rec


def _xyzw(quat_wxyz: np.ndarray) -> rr.Quaternion:
    w, x, y, z = quat_wxyz
    return rr.Quaternion(xyzw=[x, y, z, w])


def _name(model: mujoco.MjModel, kind: mujoco.mjtObj, index: int) -> str:
    return mujoco.mj_id2name(model, kind, index) or f"{kind.name.lower()}{index}"


class RerunLogger:
    """Logs one run into ``rec``. Call ``set_time`` before each topic's data."""

    def __init__(self, rec: rr.RecordingStream, model: mujoco.MjModel) -> None:
        self.rec = rec
        self.model = model
        self.data = mujoco.MjData(model)
        self._robot_bodies = [b for b in range(1, model.nbody) if _name(model, mujoco.mjtObj.mjOBJ_BODY, b).startswith("panda")]
        self._robot_qpos = np.array([model.jnt_qposadr[j] for j in range(model.njnt) if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE])
        self._cube_bodies = [b for b in range(1, model.nbody) if _name(model, mujoco.mjtObj.mjOBJ_BODY, b).startswith("cube")]
        self.stamp_ns = 0
        self._skill: np.ndarray | None = None
        self._skill_index = -1
        self._trajectories: dict[str, list[np.ndarray]] = {"ee": [], "cube": []}
        self._goal: np.ndarray | None = None
        self._planner_state: str | None = None
        self._episode: int | None = None
        self._goal_reached = False
        self._unsafe = False
        self._log_scene()

    # ------------------------------------------------------------------ scene
    def _log_scene(self) -> None:
        m = self.model
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for g in range(m.ngeom):
            body = m.geom_bodyid[g]
            body_name = _name(m, mujoco.mjtObj.mjOBJ_BODY, body)
            if body == 0:
                path = f"world/{_name(m, mujoco.mjtObj.mjOBJ_GEOM, g)}"
            elif body in self._cube_bodies:
                path = f"world/cubes/{body_name}/{_name(m, mujoco.mjtObj.mjOBJ_GEOM, g)}"
            else:
                path = f"world/panda/{body_name}/{_name(m, mujoco.mjtObj.mjOBJ_GEOM, g)}"
            archetype = self._geom_archetype(g)
            if archetype is not None:
                self.rec.log(path, archetype, static=True)

    def _geom_archetype(self, g: int):
        """The geom as a Rerun primitive in its body's frame (MuJoCo sizes are half-sizes)."""
        m = self.model
        size, pos, quat = m.geom_size[g], m.geom_pos[g], m.geom_quat[g]
        color = (np.asarray(m.geom_rgba[g]) * 255).astype(np.uint8)
        kind = m.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            return rr.Boxes3D(half_sizes=[size], centers=[pos], quaternions=[_xyzw(quat)], colors=[color], fill_mode="solid")
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], centers=[pos], colors=[color], fill_mode="solid")
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            # MuJoCo: centred, half-length size[1] along local z; Rerun: starts at the translation.
            rot = np.empty(9)
            mujoco.mju_quat2Mat(rot, quat)
            start = pos - rot.reshape(3, 3)[:, 2] * size[1]
            return rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]], translations=[start], quaternions=[_xyzw(quat)], colors=[color])
        return None  # slim's scene uses boxes, spheres and capsules only

    # ------------------------------------------------------------------ per topic
    def set_time(self, stamp_ns: int) -> None:
        self.stamp_ns = int(stamp_ns)
        self.rec.set_time(TIMELINE, duration=np.timedelta64(self.stamp_ns, "ns"))

    def log_joint_positions(self, positions: np.ndarray) -> None:
        """Move the Panda's links: forward kinematics of the 9 joint positions (7 arm + 2 fingers)."""
        self.data.qpos[self._robot_qpos] = positions
        mujoco.mj_kinematics(self.model, self.data)
        for b in self._robot_bodies:
            name = _name(self.model, mujoco.mjtObj.mjOBJ_BODY, b)
            self.rec.log(f"world/panda/{name}", rr.Transform3D(translation=self.data.xpos[b], quaternion=_xyzw(self.data.xquat[b])))

    def log_ee(self, position: np.ndarray) -> None:
        self.rec.log("world/ee", rr.Points3D([position], radii=0.01, colors=[self._color()]))
        self._extend("ee", position)

    def log_cube_poses(self, poses: np.ndarray) -> None:
        """Place the cubes: poses (n, 7), position + (w, x, y, z)."""
        for pose, body in zip(poses, self._cube_bodies):
            name = _name(self.model, mujoco.mjtObj.mjOBJ_BODY, body)
            self.rec.log(f"world/cubes/{name}", rr.Transform3D(translation=pose[:3], quaternion=_xyzw(pose[3:7])))

    def log_active_object(self, position: np.ndarray) -> None:
        """The cube the skill acts on: its trajectory and its distance to the current goal."""
        self._extend("cube", position)
        if self._goal is not None:
            distance = float(np.linalg.norm(position - self._goal))
            self.rec.log("goal/distance", rr.Scalars(distance))
            if distance < WAYPOINT_REACHED and not self._goal_reached:
                self._goal_reached = True
                self.event(f"goal {np.round(self._goal, 3).tolist()} reached ({distance:.3f} m)")

    def log_skill(self, z: np.ndarray) -> None:
        z = np.asarray(z, dtype=np.float64)
        if self._skill is not None and np.array_equal(z, self._skill):
            return
        if not z.size:  # the controller's stop: no skill, the arm holds
            self._flush_trajectories()
            self._skill = z
            self.event("skill stopped: the arm holds")
            return
        self._flush_trajectories()
        self._skill, self._skill_index = z, self._skill_index + 1
        self.rec.log("skill/z", rr.Scalars(z))
        self.event(f"skill {self._skill_index}: z = {np.round(z, 2).tolist()}")

    def log_rewards(self, components: Mapping[str, float]) -> None:
        for name, value in components.items():
            self.rec.log(f"rewards/{name}", rr.Scalars(float(value)))

    def log_safety(self, unsafe: bool, constraints: Mapping[str, bool]) -> None:
        self.rec.log("safety/unsafe", rr.Scalars(float(unsafe)))
        for name, fired in constraints.items():
            self.rec.log(f"safety/{name}", rr.Scalars(float(fired)))
        if unsafe and not self._unsafe:
            fired = ", ".join(n for n, f in constraints.items() if f)
            self.event(f"unsafe state: {fired}", level="WARN")
        self._unsafe = bool(unsafe)

    def log_goal(self, goal: np.ndarray) -> None:
        self._goal, self._goal_reached = np.asarray(goal, dtype=np.float64), False
        self.rec.log("world/goal", rr.Points3D([self._goal], radii=0.02, colors=[[255, 215, 0]]))
        self.event(f"new goal {np.round(self._goal, 3).tolist()}")

    def log_waypoints(self, points: np.ndarray) -> None:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not len(points):  # an empty Path cancels
            for entity in ("world/waypoints", "world/waypoints/points", "world/waypoints/reach"):
                self.rec.log(entity, rr.Clear(recursive=False))
            self.event("waypoints cancelled")
            return
        self.rec.log("world/waypoints", rr.LineStrips3D([points], colors=[[255, 215, 0]], radii=0.003))
        self.rec.log("world/waypoints/points", rr.Points3D(points, radii=0.012, colors=[[255, 215, 0]],
                                                           labels=[str(i) for i in range(len(points))]))
        self.rec.log("world/waypoints/reach", rr.Ellipsoids3D(centers=points, half_sizes=np.full_like(points, WAYPOINT_REACHED),
                                                              colors=[[255, 215, 0, 40]], fill_mode="solid"))
        self.event(f"trajectory of {len(points)} waypoints")

    def log_episode(self, episode: int) -> None:
        """The simulator's episode counter: a change is a world reset (its own time limit, a cube
        off the table, or commanded), where the trajectories end (no line joins two episodes)."""
        if self._episode is not None and episode != self._episode:
            self._flush_trajectories()
            self.event(f"world reset: episode {episode}")
        self._episode = episode

    def log_planner_state(self, state: str, text: str) -> None:
        self.rec.log("planner/state", rr.Scalars(float(PLANNER_STATES.index(state)) if state in PLANNER_STATES else np.nan))
        if state != self._planner_state:
            self._planner_state = state
            self.event(f"planner {text}", level="WARN" if state == "failed" else "INFO")

    def event(self, text: str, level: str = "INFO") -> None:
        self.rec.log("events", rr.TextLog(text, level=level))

    def close(self) -> None:
        """Log what is still pending; ``finish_recording`` then closes the stream."""
        self._flush_trajectories()

    # ------------------------------------------------------------------ trajectories
    def _color(self) -> np.ndarray:
        return PALETTE[max(self._skill_index, 0) % len(PALETTE)]

    def _extend(self, which: str, point: np.ndarray) -> None:
        points = self._trajectories[which]
        points.append(np.array(point, dtype=np.float64))
        if len(points) % _STRIP_EVERY == 0:
            self._log_strip(which)

    def _log_strip(self, which: str) -> None:
        points = self._trajectories[which]
        if len(points) >= 2:
            path = f"world/trajectories/{which}/skill{max(self._skill_index, 0)}"
            self.rec.log(path, rr.LineStrips3D([np.array(points)], colors=[self._color()], radii=0.004 if which == "cube" else 0.002))

    def _flush_trajectories(self) -> None:
        for which in self._trajectories:
            self._log_strip(which)
            self._trajectories[which] = []


def finish_recording(rec: rr.RecordingStream) -> None:
    """Flush and close the sinks (a .rrd gets its footer and index). A viewer that could not be
    reached (no display, closed window) is reported in one line; file sinks are complete anyway."""
    try:
        rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)
    except RuntimeError as error:
        print(f"rerun: viewer not reached: {str(error).splitlines()[0]}", file=sys.stderr)
    rec.disconnect()


class LiveView:
    """Shows a run in Rerun while it is recorded: pass ``on_message`` as a WorldRecorder listener."""

    def __init__(self, rec: rr.RecordingStream, model: mujoco.MjModel, n_cubes: int = 1) -> None:
        self.logger = RerunLogger(rec, model)
        self.n_cubes = n_cubes

    def on_message(self, name: str, message: Mapping, stamp_ns: int) -> None:
        handler = _HANDLERS.get(name)
        if handler is not None:
            self.logger.set_time(stamp_ns)
            handler(self.logger, messages.MessageView(message), self.n_cubes)

    def close(self) -> None:
        self.logger.close()


def replay(bag: BagReader, rec: rr.RecordingStream, model: mujoco.MjModel | None = None) -> int:
    """Log every message of ``bag`` the view knows into ``rec``; returns how many were logged."""
    from slim_core.world.model import SceneSpec, build_model

    bag.require(REQUIRED_TOPICS)
    n_cubes = 1
    if bag.counts().get(T.OBJECT_POSES):
        n_cubes = len(next(bag.messages([T.OBJECT_POSES])).decode().poses)
    logger = RerunLogger(rec, model or build_model(SceneSpec(n_cubes=n_cubes)))
    # A ROS run's /slim/waypoints holds what users sent, rejected paths too; /slim/plan what ran.
    handlers = {k: v for k, v in _HANDLERS.items() if not (k == T.WAYPOINTS and bag.counts().get(T.PLAN))}
    logged = 0
    for message in bag.messages():
        handler = handlers.get(message.topic)
        if handler is None:
            continue
        logger.set_time(message.stamp_ns)
        handler(logger, message.decode(), n_cubes)
        logged += 1
    logger.close()
    return logged


def _object_pose(logger: RerunLogger, msg, n_cubes: int) -> None:
    pose = messages.pose_to_array(msg.pose)
    if n_cubes == 1:  # several cubes come on /slim/object_poses instead
        logger.log_cube_poses(pose[None])
    logger.log_active_object(pose[:3])


_HANDLERS = {
    T.JOINT_STATES: lambda lg, m, _: lg.log_joint_positions(np.asarray(m.position)),
    T.EE_POSE: lambda lg, m, _: lg.log_ee(messages.pose_to_array(m.pose)[:3]),
    T.OBJECT_POSE: _object_pose,
    T.OBJECT_POSES: lambda lg, m, _: lg.log_cube_poses(np.array([messages.pose_to_array(p) for p in m.poses])),
    T.SKILL: lambda lg, m, _: lg.log_skill(np.asarray(m.data)),
    T.REWARDS: lambda lg, m, _: lg.log_rewards({k: v[0] for k, v in messages.array_fields(m).items()}),
    T.SAFETY: lambda lg, m, _: lg.log_safety(*messages.safety_from_diagnostics(m)),
    T.GOAL: lambda lg, m, _: lg.log_goal(messages.point_to_array(m.pose.position)),
    T.WAYPOINTS: lambda lg, m, _: lg.log_waypoints(np.array([messages.point_to_array(p.pose.position) for p in m.poses])),
    T.DIAGNOSTICS: lambda lg, m, _: _diagnostics(lg, m),
    T.PLAN: lambda lg, m, _: lg.log_waypoints(np.array([messages.point_to_array(p.pose.position) for p in m.poses])),
    T.PLANNER_STATUS: lambda lg, m, _: _planner_status(lg, m),
    T.RESET: lambda lg, m, _: lg.event(f"reset requested (seed {int(m.data)})"),
    T.EPISODE: lambda lg, m, _: lg.log_episode(int(m.data)),
}


def _planner_status(logger: RerunLogger, msg) -> None:
    for status in msg.status:
        state = next((v.value for v in status.values if v.key == "state"), "")
        logger.log_planner_state(state, status.message)


def _diagnostics(logger: RerunLogger, msg) -> None:
    for status in msg.status:
        level = status.level if isinstance(status.level, int) else ord(status.level)
        if level >= messages.WARN:
            logger.event(f"{status.name}: {status.message}", level="WARN" if level == messages.WARN else "ERROR")
