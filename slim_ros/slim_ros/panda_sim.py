"""panda_sim: the MuJoCo Panda world, stepped in real time (or faster), on ROS topics.

Publishes the observation (in a world of several cubes followed by every cube's state, from which
the lockstep nodes observe a handover's state with the next cube), joint states, tool and cube
poses (and /clock) every control step, and the episode counter (/slim/episode, transient local) at start and after every reset,
its own (time limit, a cube off the table) or commanded; applies each validated arm command
for one step (``slim_core.runtime.sim_loop``).
With ``real_time_factor`` 0 it runs unthrottled: it steps as soon as the command answering the
last observation arrives, or after one control period (wall time) without one.
With ``lockstep`` (``slim_core.runtime.lockstep``; needs ``publish_clock``) it steps only on the
command stamped with the current state's time, however long that takes, never on its own (no
holds before a plan starts), and republishes the state it waits on every
``LOCKSTEP_REPUBLISH_S``, so nodes that joined later get it and a lost answer is sent again; an
answer that comes again for a state already stepped is dropped without a word.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

from geometry_msgs.msg import PoseArray, PoseStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Joy
from std_msgs.msg import Int64

from slim_core.layout import OBS
from slim_core.recording import messages as m
from slim_core.recording import topics as rec
from slim_core.runtime.sim_loop import ANSWER_WINDOW, RealTimePacer, SimLoop
from slim_core.runtime.validation import InvalidMessage, RateLimit, StampPolicy, validate_reset_seed
from slim_core.world.world import NO_TIME_LIMIT, PandaWorld, WorldConfig
from slim_ros.plumbing import Reporter, SourceCheck, guarded, joy_to_action, parameter_declarer, qos, run, stamp_ns, to_msg

LOCKSTEP_REPUBLISH_S = 1.0  # wall seconds a lockstep state waits unanswered before it is published again


class PandaSim(Node):
    def __init__(self, **node_options) -> None:
        super().__init__("panda_sim", **node_options)
        p = self._declare_parameters()
        config = WorldConfig(n_cubes=p["n_cubes"], control_hz=p["control_hz"], episode_steps=p["episode_steps"] or NO_TIME_LIMIT)
        self.loop = SimLoop(PandaWorld(config, n_envs=1, seed=p["seed"]))
        self.real_time_factor = p["real_time_factor"]
        self.publish_clock = p["publish_clock"]
        self.lockstep = p["lockstep"]
        if self.lockstep and not self.publish_clock:
            raise ValueError("lockstep needs publish_clock: true (a waiting world's states must not go stale in wall time)")
        self.state_ns: int | None = None  # the stamp of the state last published
        self.episode_start_ns = 0  # the stamp of the current episode's first state
        self.state_published_s = 0.0  # when (perf_counter)
        self.stats_path = p["stats_path"]
        self.frames = tuple(p["command_frames"])
        self.stamp_policy = StampPolicy(max_age_s=p["command_max_age_s"])
        self.resets = RateLimit(p["reset_min_interval_s"], "reset")
        self.report = Reporter(self)

        self.pub_obs = self.create_publisher(JointState, rec.OBSERVATION, qos(rec.OBSERVATION))
        self.pub_joints = self.create_publisher(JointState, rec.JOINT_STATES, qos(rec.JOINT_STATES))
        self.pub_ee = self.create_publisher(PoseStamped, rec.EE_POSE, qos(rec.EE_POSE))
        self.pub_object = self.create_publisher(PoseStamped, rec.OBJECT_POSE, qos(rec.OBJECT_POSE))
        self.pub_objects = self.create_publisher(PoseArray, rec.OBJECT_POSES, qos(rec.OBJECT_POSES))
        self.pub_clock = self.create_publisher(Clock, rec.CLOCK, qos(rec.CLOCK)) if self.publish_clock else None
        self.pub_episode = self.create_publisher(Int64, rec.EPISODE, qos(rec.EPISODE))
        self.published_episode: int | None = None
        # Arm commands are applied only from the safety monitor (p["command_source"]), in the order of
        # the states they answer (their stamps): one for an older state than the last is refused, a hold
        # and a command for the same state share its stamp.
        self.command_source = SourceCheck(self, rec.ARM_COMMAND, p["command_source"], self.stamp_policy, repeats=True)
        self.command_source.subscription = self.create_subscription(
            Joy, rec.ARM_COMMAND, guarded(self.on_command, self.failed), qos(rec.ARM_COMMAND))
        self.create_subscription(Int64, rec.RESET, guarded(self.on_reset, self.failed), qos(rec.RESET))
        self.create_subscription(Int64, rec.ACTIVE_CUBE, guarded(self.on_active_cube, self.failed), qos(rec.ACTIVE_CUBE))

        period = self.loop.control_dt / self.real_time_factor if self.real_time_factor > 0 else self.loop.control_dt
        self.pacer = RealTimePacer(period) if self.real_time_factor > 0 else None
        self.period = period
        self.timer = self.create_timer(period, guarded(self.on_timer, self.failed))
        self.publish_state()
        # SIGUSR1 restarts the statistics window: benchmarks send it once the whole graph is up.
        signal.signal(signal.SIGUSR1, lambda *_: self.loop.restart_stats())
        mode = ("deterministic lockstep" if self.lockstep else f"{self.real_time_factor:g}x real time"
                if self.real_time_factor > 0 else "unthrottled")
        self.get_logger().info(f"panda_sim ready: {config.control_hz:g} Hz control, {mode}, {config.n_cubes} cube(s)")

    def _declare_parameters(self) -> dict:
        declare = parameter_declarer(self)
        return {
            "control_hz": declare("control_hz", 20.0, "control steps per simulated second",
                                  floating_point_range=[FloatingPointRange(from_value=1.0, to_value=500.0)]),
            "real_time_factor": declare("real_time_factor", 1.0, "simulated / wall time; 0 = unthrottled, as fast as the graph answers (deterministic stepping: lockstep)",
                                        floating_point_range=[FloatingPointRange(from_value=0.0, to_value=100.0)]),
            "n_cubes": declare("n_cubes", 1, "cubes on the table", integer_range=[IntegerRange(from_value=1, to_value=8)]),
            "seed": declare("seed", 0, "random seed of the world's resets"),
            "episode_steps": declare("episode_steps", 0, "control steps before the world resets itself; 0 = never "
                                     "(it still resets on /slim/reset and when a cube leaves the table)",
                                     integer_range=[IntegerRange(from_value=0, to_value=2**31 - 1)]),
            "publish_clock": declare("publish_clock", False, "publish /clock and stamp everything in simulated time "
                                     "(the other nodes then need use_sim_time)"),
            "command_frames": declare("command_frames", ["world"], "frame_ids accepted on arm commands"),
            "command_max_age_s": declare("command_max_age_s", 0.25, "arm commands stamped longer ago are stale",
                                         floating_point_range=[FloatingPointRange(from_value=0.001, to_value=10.0)]),
            "command_source": declare("command_source", "safety_monitor", "the only node whose /slim/arm_command is applied "
                                      "(any other publisher on the topic holds the arm and is reported)"),
            "reset_min_interval_s": declare("reset_min_interval_s", 1.0, "resets closer together than this are refused",
                                            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=3600.0)]),
            "lockstep": declare("lockstep", False, "step only on the command stamped with the current state's time, "
                                "never without one (deterministic; needs publish_clock and the lockstep nodes; "
                                "real_time_factor is then ignored)"),
            "stats_path": declare("stats_path", "", "write loop statistics (rate, latency) as JSON here on shutdown"),
        }

    # ------------------------------------------------------------------ callbacks
    def now_ns(self) -> int:
        """Stamps and staleness in the graph's time: simulated with publish_clock, else the node clock."""
        if self.publish_clock:
            return self.loop.sim_time_ns
        return self.get_clock().now().nanoseconds

    def on_command(self, msg: Joy) -> None:
        received = time.perf_counter()
        now = self.now_ns()
        try:
            action = joy_to_action(msg, now, self.frames, self.stamp_policy)
            if stamp_ns(msg.header.stamp) < self.episode_start_ns:
                raise InvalidMessage(f"stamped {stamp_ns(msg.header.stamp)} ns, before this episode's first state "
                                     f"({self.episode_start_ns} ns): computed for the world before its reset")
            if self.lockstep and self.state_ns is not None and stamp_ns(msg.header.stamp) < self.state_ns:
                return  # the answer to a state already stepped, sent again while it was on its way
            if self.lockstep and stamp_ns(msg.header.stamp) != self.state_ns:
                raise InvalidMessage("lockstep: not the answer to the current state")
            self.command_source.admit(stamp_ns(msg.header.stamp), now)  # last: a refused command sets no order
        except InvalidMessage as error:
            self.reject(str(error))
            return
        # Stamped (by its sender's clock, the graph's) before the latest state went out: computed for an older one.
        for_latest = self.state_ns is None or stamp_ns(msg.header.stamp) >= self.state_ns
        answers_latest = self.loop.submit(action, received, for_latest)
        # Lockstep (only the answer gets here), unthrottled, or catching up after a stall: the answer
        # to the last observation steps at once.
        if self.lockstep or (answers_latest and (self.pacer is None or self.pacer.behind(time.perf_counter()))):
            self.advance()

    def on_timer(self) -> None:
        now = time.perf_counter()
        if self.lockstep:
            if now - self.state_published_s > LOCKSTEP_REPUBLISH_S:
                self.publish_state()
            return
        waiting = self.loop.stats.awaiting_since
        # An answer still in flight takes the step itself when it lands (lockstep, catching up);
        # one that has not come within a period is given up: hold. With nobody to answer
        # (the simulator alone), nothing is waited for and the timer keeps the rate.
        answering = self.command_source.subscription.get_publisher_count() > 0
        if answering and waiting is not None and now - waiting < self.period * ANSWER_WINDOW:
            return
        if self.pacer is None or self.pacer.due(now):
            self.advance()

    def on_reset(self, msg: Int64) -> None:
        try:
            seed = validate_reset_seed(msg.data)
            self.resets.check(time.monotonic_ns())
        except InvalidMessage as error:
            self.reject(str(error), what="reset")
            return
        self.loop.reset(seed)
        self.get_logger().info(f"world reset (seed {msg.data}): episode {self.loop.episode}")
        self.publish_state()

    def on_active_cube(self, msg: Int64) -> None:
        try:
            self.loop.set_active_object(int(msg.data))
        except ValueError as error:
            self.reject(str(error), what="active cube")
            return
        self.get_logger().info(f"active cube {msg.data}")

    # ------------------------------------------------------------------ helpers
    def advance(self) -> None:
        now = time.perf_counter()
        if self.pacer is not None:
            self.pacer.stepped(now)
        result = self.loop.step(now)
        if result.terminated[0] or result.truncated[0]:
            why = "a cube left the table" if result.terminated[0] else "episode_steps reached"
            self.get_logger().info(f"world reset itself ({why}): episode {self.loop.episode}")
        self.publish_state()

    def publish_state(self) -> None:
        world, obs = self.loop.world, self.loop.obs
        stamp = self.now_ns()
        if self.publish_clock:
            self.pub_clock.publish(to_msg(Clock, m.clock(stamp)))
        if self.loop.episode != self.published_episode:  # before the new episode's state, so it is judged as new
            self.published_episode, self.episode_start_ns = self.loop.episode, stamp
            self.pub_episode.publish(Int64(data=self.published_episode))
        self.pub_joints.publish(to_msg(JointState, m.joint_state(stamp, world.joint_names, world.joint_positions()[0], world.joint_velocities()[0])))
        self.pub_ee.publish(to_msg(PoseStamped, m.pose_stamped(stamp, OBS.get(obs, "ee_pos"), OBS.get(obs, "ee_quat"))))
        self.pub_object.publish(to_msg(PoseStamped, m.pose_stamped(stamp, OBS.get(obs, "object_pos"), OBS.get(obs, "object_quat"))))
        self.pub_objects.publish(to_msg(PoseArray, m.pose_array(stamp, world.object_poses()[0])))
        # The observation goes last: the executor answers it at once, the rest is already out.
        self.state_ns, self.state_published_s = stamp, time.perf_counter()
        self.loop.published(self.state_published_s)
        # In a world of several cubes every cube's state follows, so that the lockstep nodes observe state t
        # with the cube the planner's verdict on t names (a handover's new cube: ``showing_cube``).
        cubes = world.object_states()[0] if world.config.n_cubes > 1 else None
        self.pub_obs.publish(to_msg(JointState, m.observation(stamp, obs, world.gripper_state()[0], cubes)))

    def reject(self, reason: str, what: str = "arm command") -> None:
        self.report(m.ERROR, f"dropped {what}: {reason}")

    def failed(self, reason: str) -> None:
        """A callback raised: the step it was part of is lost, the next one holds unless commanded."""
        self.report(m.ERROR, f"{reason} (the simulator runs on; the arm holds until the next command)")

    def close(self) -> None:
        summary = self.loop.stats.summary(self.loop.world.config.control_hz)
        if self.stats_path:
            Path(self.stats_path).write_text(json.dumps(summary, indent=2))
        self.get_logger().info("loop statistics: " + json.dumps(summary))


def main(args: list[str] | None = None) -> int:
    return run(PandaSim, args if args is not None else sys.argv)


if __name__ == "__main__":
    sys.exit(main())
