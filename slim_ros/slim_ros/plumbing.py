"""What every slim node shares: QoS from the topic table, dict -> rclpy message, main()."""

from __future__ import annotations

import faulthandler
import inspect
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from slim_core.recording import messages as m
from slim_core.recording import topics as rec
from slim_core.recording.messages import fill_ros_message
from slim_core.recording.messages import stamp_to_ns as stamp_ns  # one stamp conversion, re-exported for the nodes
from slim_core.runtime.graph import STACKS_SIGNAL, executor_choice
from slim_core.runtime.netns import require_confinement
from slim_core.runtime.topics import LINKS
from slim_core.runtime.validation import InvalidMessage, Publisher, StampPolicy, TrustedSource, validate_arm_command


def qos(topic: str, depth: int | None = None) -> QoSProfile:
    """The QoS the topic table gives ``topic``; ``depth`` replaces its queue depth (which matching ignores)."""
    q = LINKS[topic].topic.qos
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=q.depth if depth is None else depth,
        reliability=ReliabilityPolicy.RELIABLE if q.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if q.durability == "transient_local" else DurabilityPolicy.VOLATILE,
    )


def to_msg(msg_type: type, data: Mapping[str, Any]) -> Any:
    """A ROS-shaped dict as an rclpy message of ``msg_type``."""
    msg = fill_ros_message(msg_type(), _bytes_levels(data))
    return msg


def _bytes_levels(data: Mapping[str, Any]) -> Mapping[str, Any]:
    # DiagnosticStatus.level is a ROS `byte`: rclpy wants bytes, the dict builders give ints.
    if "status" in data:
        data = dict(data, status=[dict(s, level=bytes([s["level"]])) for s in data["status"]])
    return data


def parameter_declarer(node: Node) -> Callable[..., Any]:
    """``declare(name, default, description, **descriptor_fields) -> value``: one parameter of
    ``node`` declared up front with its descriptor (ranges, read-only, ...); every node uses it."""

    def declare(name: str, default: Any, description: str, **fields: Any) -> Any:
        return node.declare_parameter(name, default, ParameterDescriptor(description=description, **fields)).value

    return declare


def joy_to_action(msg: Any, now_ns: int, frames: tuple[str, ...], stamp_policy: StampPolicy) -> np.ndarray:
    """The validated (7,) action of a sensor_msgs/Joy arm command; InvalidMessage says why not."""
    return validate_arm_command(
        msg.axes, msg.buttons, stamp_ns=stamp_ns(msg.header.stamp), now_ns=now_ns,
        frame_id=msg.header.frame_id, frames=frames, stamp_policy=stamp_policy,
    )


class SourceCheck:
    """A ``TrustedSource`` for one of a node's subscriptions: call ``admit(stamp, now)`` in its callback.

    The graph's list of the topic's publishers is asked for again only when the DDS match count
    changes, after a refused message, or ``LIST_REFRESH_S`` after the last time: the query took a
    quarter of a millisecond, on every observation before the monitor could judge its command."""

    LIST_REFRESH_S = 0.5

    def __init__(self, node: Node, topic: str, trusted_node: str, policy: StampPolicy, repeats: bool = False) -> None:
        self.node = node
        self.source = TrustedSource(topic, Publisher(node.get_namespace(), trusted_node), policy, repeats)
        self.subscription: Any = None
        self._listed: tuple[float, int, list[Publisher]] | None = None  # (when, match count, publishers)

    def admit(self, stamp_ns: int, now_ns: int) -> None:
        """Raises InvalidMessage unless the message stamped ``stamp_ns`` (its header's, in the graph's
        time) may be acted on at ``now_ns``."""
        matched, publishers = self._publishers()
        try:
            self.source.admit(publishers, matched, stamp_ns, now_ns)
        except InvalidMessage:
            self._listed = None
            raise

    def _publishers(self) -> tuple[int, list[Publisher]]:
        matched, now = self.subscription.get_publisher_count(), time.monotonic()
        if self._listed is None or self._listed[1] != matched or now - self._listed[0] > self.LIST_REFRESH_S:
            listed = self.node.get_publishers_info_by_topic(self.source.topic)
            self._listed = (now, matched, [Publisher(i.node_namespace, i.node_name, bytes(i.endpoint_gid)) for i in listed])
        return matched, self._listed[2]


class Reporter:
    """A node's error and warning lines: to its log and to /diagnostics; the same line again
    within ``repeat_s`` is counted, not repeated (a flood of bad messages must not become a
    flood of reports)."""

    def __init__(self, node: Node, repeat_s: float = 1.0) -> None:
        self.node = node
        self.repeat_s = repeat_s
        self.publisher = node.create_publisher(DiagnosticArray, rec.DIAGNOSTICS, qos(rec.DIAGNOSTICS))
        self._last: dict[str, float] = {}
        self.suppressed = 0

    def __call__(self, level: int, message: str) -> None:
        now = time.monotonic()
        if now - self._last.get(message, -np.inf) < self.repeat_s:
            self.suppressed += 1
            return
        self._last[message] = now
        # rclpy's logger binds one severity to each call site: two calls, not one with a chosen method.
        if level == m.ERROR:
            self.node.get_logger().error(message)
        else:
            self.node.get_logger().warning(message)
        stamp = self.node.get_clock().now().nanoseconds
        self.publisher.publish(to_msg(DiagnosticArray, m.node_status(stamp, self.node.get_name(), level, message)))


def ready_when_matched(node: Node, endpoints: list, message: str) -> None:
    """Log ``message`` (the "<node> ready" line launchers wait for) once every endpoint, a
    publisher or a subscription, has a match: from then on nothing sent on them is lost. Under
    ``use_sim_time`` also once the node's clock has started: a node still at time 0 judges a
    message stamped by the graph's clock as far in the future (in lockstep a goal the controller
    rejected so, before its first /clock, was never sent again: the graph waited for ever)."""
    def matched(endpoint) -> bool:
        count = endpoint.get_subscription_count if hasattr(endpoint, "get_subscription_count") else endpoint.get_publisher_count
        return count() > 0

    def clock_started() -> bool:
        return not node.get_parameter("use_sim_time").value or node.get_clock().now().nanoseconds > 0

    def check() -> None:
        if all(matched(e) for e in endpoints) and clock_started():
            timer.cancel()
            node.get_logger().info(message)

    # Steady time: with use_sim_time a ROS-time timer waits for /clock, which a lockstep world
    # holds still until the graph answers.
    timer = node.create_timer(0.02, check, clock=Clock(clock_type=ClockType.STEADY_TIME))


def report_timings(node: Node, name: str, seconds: list[float], count_key: str, path: str, label: str,
                   extra: Mapping[str, float] | None = None) -> None:
    """ms percentiles of ``seconds`` as ``{name}_ms_p50/_p90/_max`` (+ their count and ``extra``): logged,
    and written as JSON to ``path`` when one is given (benchmarks read it on shutdown)."""
    if not seconds:
        return
    ms = np.asarray(seconds) * 1e3
    summary = {f"{name}_ms_p50": float(np.percentile(ms, 50)), f"{name}_ms_p90": float(np.percentile(ms, 90)),
               f"{name}_ms_max": float(ms.max()), count_key: len(ms), **(extra or {})}
    if path:
        Path(path).write_text(json.dumps(summary, indent=2))
    node.get_logger().info(f"{label}: {json.dumps(summary)}")


def guarded(callback: Callable, on_failure: Callable[[str], None]) -> Callable:
    """``callback`` (a subscription's, taking the message, or a timer's, taking nothing) that never
    raises: an exception is passed to ``on_failure`` as one line and the node runs on."""

    def failed(error: Exception) -> None:
        try:
            on_failure(f"{getattr(callback, '__name__', 'callback')} failed: {type(error).__name__}: {error}")
        except Exception:  # noqa: BLE001 - the report itself failed (context going down): nothing left to tell
            pass

    if not inspect.signature(callback).parameters:
        def wrapper():
            try:
                callback()
            except Exception as error:  # noqa: BLE001 - the node must outlive any one callback
                failed(error)
    else:
        def wrapper(msg):
            try:
                callback(msg)
            except Exception as error:  # noqa: BLE001
                failed(error)
    return wrapper


# How often a spinning node looks at its stop flag (s): the shutdown's latency, and nothing else.
STOP_POLL_S = 0.1
DRAIN_QUIET_S = 0.05  # a stopping node that drains (``drain_on_stop_s``) is done once this long passes with nothing to serve
# rclpy's own teardown (executor shutdown, destroy_node, context shutdown) is given this long once the
# nodes' files are closed; it hung once in a few hundred stops, stuck in destroy_node (rclpy 7.1).
TEARDOWN_LIMIT_S = 4.0


def run(node_factory: Callable[[], Node] | tuple[Callable[[], Node], ...], args: list[str] | None = None) -> int:
    """Start node(s) on one executor; shut down cleanly on Ctrl-C / SIGINT / SIGTERM.

    The executor is rclpy's EventsExecutor (``rclpy.experimental``): it dispatches each message as
    the middleware reports it, where the SingleThreadedExecutor rebuilds its wait set from every
    entity of the node in Python on every wake-up. On the 2-core VM that cost about 0.4 ms per hop,
    three hops from observation to command (README, ROS *Speed*). ``SLIM_ROS_EXECUTOR=single``
    selects the SingleThreadedExecutor instead. Its MultiThreadedExecutor collapses to a few Hz in
    rclpy 7.1.6. The EventsExecutor of this release raises SystemError on a callback that asks for
    MessageInfo, so no slim callback does: stamps come from the messages' headers.

    The network rule is checked before rclpy touches DDS.

    The signals are this function's, not rclpy's: rclpy's handler shuts the context down from
    another thread, and an executor caught between two waits then either fails to build its wait
    set ("the given context is not valid", exit 1) or never wakes (killed after the graph's stop
    timeout); 4 of 15 `slim ros run` stops went one of those ways. Here a signal only sets a flag,
    the executor spins in STOP_POLL_S slices and, once the flag is up, the callback in progress has
    finished, the nodes close and the context goes down on this thread; rclpy's part of that is
    abandoned after TEARDOWN_LIMIT_S (``teardown_limit``).
    """
    factories = node_factory if isinstance(node_factory, tuple) else (node_factory,)
    require_confinement("this node")
    executor_class = chosen_executor()
    faulthandler.register(STACKS_SIGNAL, all_threads=True)  # a hang's report: Graph.stop sends it before SIGKILL
    stop: list[int] = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda received, frame: stop.append(received))
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[Node] = []
    code = 0
    executor = None
    try:
        executor = executor_class()
        for factory in factories:
            nodes.append(factory())
            executor.add_node(nodes[-1])
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=STOP_POLL_S)
        drain_s = max((getattr(node, "drain_on_stop_s", 0.0) for node in nodes), default=0.0)
        if stop and drain_s > 0 and rclpy.ok():
            _drain(executor, drain_s)
    except ExternalShutdownException:
        pass
    except (ValueError, FileNotFoundError) as error:  # bad parameters or files: one line, not a traceback
        print(f"{getattr(factory, '__name__', 'node')}: {error}", file=sys.stderr)
        code = 1
    finally:
        for node in nodes:
            close = getattr(node, "close", None)
            if close is not None:
                close()
        # The executor lets go of the nodes' entities before they are destroyed. The other order hung
        # the EventsExecutor (rclpy 7.1.5) in about one `slim ros run` stop of six, stuck in an event
        # handler's __exit__ under executor.shutdown(): the handler, already marked for destruction,
        # was destroyed while the executor unregistered its callback (the lock it then waits on is
        # not seen from Python). 0 hangs in 42 stops in this order.
        with teardown_limit(TEARDOWN_LIMIT_S, code):
            if executor is not None:
                executor.shutdown()
            for node in nodes:
                node.destroy_node()
            rclpy.try_shutdown()
    return code


@contextmanager
def teardown_limit(seconds: float, code: int) -> Iterator[None]:
    """Exit with ``code`` if the block still runs after ``seconds``: it is rclpy's teardown, the nodes'
    work and files are done, and a stop that hung would be killed by its launcher instead. The stacks
    go to stderr (the node's log) first, so a hang still says where it was. A Python thread needs the
    GIL, so C code that hangs holding it is ended by faulthandler's own thread 2 s later (status 1)."""
    def abandon() -> None:
        print(f"rclpy's teardown still running after {seconds:g} s; exiting without it (stacks follow)", file=sys.stderr, flush=True)
        faulthandler.dump_traceback(all_threads=True)
        os._exit(code)

    timer = threading.Timer(seconds, abandon)
    timer.daemon = True
    timer.start()
    faulthandler.dump_traceback_later(seconds + 2.0, exit=True)
    try:
        yield
    finally:
        timer.cancel()
        faulthandler.cancel_dump_traceback_later()


def _drain(executor: Executor, seconds: float) -> None:
    """Serve what is still queued or comes in within DRAIN_QUIET_S of the last, for at most ``seconds``: a
    recorder stopped together with the graph writes the messages its publishers sent just before."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        began = time.monotonic()
        executor.spin_once(timeout_sec=DRAIN_QUIET_S)
        if time.monotonic() - began >= DRAIN_QUIET_S:
            return


def chosen_executor() -> Callable[[], Executor]:
    """The executor class ``SLIM_ROS_EXECUTOR`` names (``slim_core.runtime.graph.EXECUTORS``); an rclpy
    without the EventsExecutor (older Jazzy releases) gets the SingleThreadedExecutor, and says so."""
    try:
        choice = executor_choice()
    except ValueError as error:
        raise SystemExit(str(error)) from None
    if choice == "single":
        return SingleThreadedExecutor
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        print("this rclpy has no EventsExecutor: spinning on the SingleThreadedExecutor (slower)", file=sys.stderr)
        return SingleThreadedExecutor
    return EventsExecutor
