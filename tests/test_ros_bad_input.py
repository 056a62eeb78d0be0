"""Every subscriber rejects bad input: one clear error on /diagnostics, the message dropped,
the node still running, and nothing bad reaching the simulator."""

from __future__ import annotations

import time

import numpy as np
import pytest

from slim_core.layout import OBS, OBS_DIM
from slim_core.recording import topics as rec
from slim_ros.plumbing import stamp_ns
from ros_support import float_array, start_graph

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def graph():
    graph = start_graph({
        "panda_sim": {"real_time_factor": 1.0},
        "skill_executor": {},
        "safety_monitor": {"command_timeout_s": 0.25},
    })
    probe = graph.probe
    graph.spin_until(lambda: probe.pub_skill.get_subscription_count() >= 2, 10, "executor and monitor on /slim/skill")
    graph.spin_until(lambda: probe.pub_request.get_subscription_count() >= 1, 10, "the monitor on the request topic")
    sim, monitor = graph.nodes["panda_sim"], graph.nodes["safety_monitor"]
    graph.spin_until(lambda: sim.command_source.subscription.get_publisher_count() >= 1, 10, "the monitor on /slim/arm_command")
    graph.spin_until(lambda: monitor.observation_source.subscription.get_publisher_count() >= 1, 10, "the simulator's observations")
    graph.spin_until(lambda: graph.nodes["safety_monitor"].monitor.obs is not None, 10, "the monitor's first observation")
    graph.applied = []
    loop = graph.nodes["panda_sim"].loop
    submit = loop.submit
    loop.submit = lambda action, *rest: (graph.applied.append(np.array(action)), submit(action, *rest))[1]
    yield graph
    graph.shutdown()


def expect_rejection(graph, node: str, *parts: str) -> None:
    """Wait until ``node`` reports, on /diagnostics, a message that contains every one of ``parts``."""
    try:
        graph.spin_until(lambda: any(all(p in m for p in parts) for m in graph.probe.statuses(node)), 5,
                         f"{node} to report {parts}")
    except AssertionError as error:  # say what it reported instead: a timing failure then names itself
        raise AssertionError(f"{error}; its last reports: {graph.probe.statuses(node)[-5:]}") from None


BAD_COMMANDS = [
    ("nan", dict(axes=[np.nan, 0, 0, 0, 0, 0]), "contains NaN/Inf at index [0]"),
    ("inf", dict(axes=[0, 0, 0, 0, 0, -np.inf]), "contains NaN/Inf at index [5]"),
    ("length", dict(axes=[0.1] * 7), "has 7 values, expected 6"),
    ("range", dict(axes=[0, 0, 0, 0, 0, 1.2]), "axis 5 = 1.2 is outside [-1, 1]"),
    ("buttons", dict(axes=[0] * 6, buttons=[3]), "gripper 0 (open) or 1 (close)"),
    ("frame", dict(axes=[0] * 6, frame_id="map"), "unknown frame_id 'map'"),
    ("stale", dict(axes=[0] * 6, age_s=1.0), "is stale: stamped"),
]


@pytest.mark.parametrize(("case", "fields", "reason"), BAD_COMMANDS, ids=[c[0] for c in BAD_COMMANDS])
def test_monitor_rejects_bad_requests_and_keeps_running(graph, case, fields, reason):
    probe = graph.probe
    bad = probe.joy(**fields)
    probe.pub_request.publish(bad)
    expect_rejection(graph, "safety_monitor", reason)
    assert all(c.header.stamp != bad.header.stamp for c in probe.commands)  # nothing forwarded
    # Still alive: a valid request right after is forwarded.
    good = probe.joy([0.1, 0, 0, 0, 0, 0])
    probe.pub_request.publish(good)
    graph.spin_until(lambda: any(c.header.stamp == good.header.stamp for c in probe.commands), 5, "the valid request forwarded")


def test_simulator_applies_commands_only_from_the_monitor(graph):
    """A rogue publisher on /slim/arm_command (valid, full-speed commands at 200 Hz) drives nothing."""
    probe, sim = graph.probe, graph.nodes["panda_sim"]
    rogue = probe.pub_command  # created now: from here on the topic has a stranger on it
    start = np.array(graph.nodes["panda_sim"].loop.obs)
    applied = len(graph.applied)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        rogue.publish(probe.joy([1.0, 0, 0, 0, 0, 0]))
        graph.spin_for(0.005)
    expect_rejection(graph, "panda_sim", "has publishers other than /safety_monitor: /probe")
    assert len(graph.applied) == applied  # nothing applied, not even the monitor's holds: the arm holds
    moved = np.linalg.norm(OBS.get(sim.loop.obs, "ee_pos") - OBS.get(start, "ee_pos"))
    assert moved < 0.01
    probe.drop_publisher(rec.ARM_COMMAND)  # the stranger leaves: the monitor's commands count again
    graph.spin_until(lambda: len(graph.applied) > applied + 3, 10, "the monitor's commands applied again")


BAD_SKILLS = [
    ("zero", [0.0] * 6, "cannot be normalized"),
    ("nan", [np.nan, 1, 0, 0, 0, 0], "contains NaN/Inf at index [0]"),
    ("length", [1.0] * 5, "has 5 values, expected 6"),
]


@pytest.mark.parametrize(("case", "values", "reason"), BAD_SKILLS, ids=[c[0] for c in BAD_SKILLS])
def test_executor_rejects_bad_skills(graph, case, values, reason):
    graph.probe.pub_skill.publish(float_array(values))
    expect_rejection(graph, "skill_executor", "dropped skill vector: skill vector z " + reason)
    # No valid skill has been sent yet in this module: the bad one must not have been selected.
    assert graph.nodes["skill_executor"].executor_core.skill is None


BAD_OBSERVATIONS = [
    ("nan", np.r_[np.nan, np.zeros(OBS_DIM - 1)], "observation contains NaN/Inf at index [0]"),
    ("length", np.zeros(OBS_DIM - 1), f"observation has {OBS_DIM - 1} values, expected {OBS_DIM}"),
    ("names", np.zeros(OBS_DIM), "observation value 16 is named 'joint_vel[0]', expected 'object_pos[0]'"),
]


@pytest.mark.parametrize(("case", "values", "reason"), BAD_OBSERVATIONS, ids=[c[0] for c in BAD_OBSERVATIONS])
def test_executor_rejects_bad_observations_and_the_monitor_any_not_from_the_simulator(graph, case, values, reason):
    msg = graph.probe.observation(values)
    if case == "names":  # the values of another layout: joint velocities where the cube's position belongs
        msg.name = list(OBS.element_names[:16] + OBS.element_names[8:16] + OBS.element_names[24:])
    graph.probe.pub_observation.publish(msg)
    expect_rejection(graph, "skill_executor", "dropped observation: " + reason)
    expect_rejection(graph, "safety_monitor", "dropped observation: ", "has publishers other than /panda_sim: /probe")
    graph.probe.drop_publisher(rec.OBSERVATION)


OBSERVATION_STAMPS = [
    ("stale", 1.0, "is stale: stamped"),
    ("future", -1.0, "ms in the future"),
    ("replayed", 0.0, "is out of order or replayed"),
]


@pytest.mark.parametrize(("case", "age_s", "reason"), OBSERVATION_STAMPS, ids=[c[0] for c in OBSERVATION_STAMPS])
def test_the_monitor_judges_an_observation_by_its_own_stamp(graph, case, age_s, reason):
    """As if the simulator had sent it: the header stamp, the time of the state, decides, and the
    monitor holds until a good one comes."""
    probe, sim, monitor = graph.probe, graph.nodes["panda_sim"], graph.nodes["safety_monitor"]
    msg = probe.observation(sim.loop.obs, age_s)
    if case == "replayed":  # accepted once (a fresh state), then sent again with its stamp
        monitor.on_observation(msg)
        assert monitor.observed_ns == stamp_ns(msg.header.stamp)
    monitor.on_observation(msg)
    assert monitor.observed_ns is None  # nothing fresh to judge commands against: it holds
    expect_rejection(graph, "safety_monitor", "dropped observation: message on /slim/observation ", reason)


def test_a_spoofed_observation_stream_makes_the_monitor_hold(graph):
    """One real state republished at 200 Hz while a skill runs: the monitor refuses every
    observation (its source is not only the simulator), so it judges nothing and holds."""
    probe, sim, monitor = graph.probe, graph.nodes["panda_sim"], graph.nodes["safety_monitor"]
    start = probe.observation(sim.loop.obs)  # a real state of this robot, sent again and again
    probe.pub_skill.publish(float_array([1.0, 0, 0, 0, 0, 0]))
    spoof = probe.pub_observation
    applied = len(graph.applied)
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        spoof.publish(start)
        graph.spin_for(0.005)
    expect_rejection(graph, "safety_monitor", "no fresh observation from the simulator: cannot judge commands, holding")
    late = graph.applied[applied:][10:]  # after the last good observation went stale (0.25 s)
    assert late and all(np.all(a[:6] == 0.0) for a in late)
    probe.drop_publisher(rec.OBSERVATION)
    probe.pub_skill.publish(float_array([]))  # stop the skill again


def test_executor_still_acts_after_all_the_bad_input(graph):
    probe = graph.probe
    probe.pub_skill.publish(float_array([1.0, 0, 0, 0, 0, 0]))
    n = len(probe.requests)
    graph.spin_until(lambda: len(probe.requests) >= n + 5, 10, "executor commands after a valid skill")
    np.testing.assert_allclose(graph.nodes["skill_executor"].executor_core.skill, [1, 0, 0, 0, 0, 0])


def test_executor_loads_the_policy_file_it_is_given_and_refuses_a_missing_one(tmp_path):
    from slim_core.learning.policy import SkillPolicy

    policy = SkillPolicy.untrained(seed=3)
    path = policy.save(tmp_path / "policy.pt")
    other = start_graph({"skill_executor": {"policy_path": str(path)}})
    try:
        loaded = other.nodes["skill_executor"].executor_core.policy
        assert loaded.description == policy.description
        obs, z = np.zeros((1, OBS_DIM)), np.array([[1.0, 0, 0, 0, 0, 0]])
        np.testing.assert_array_equal(loaded.act(obs, z), policy.act(obs, z))
    finally:
        other.shutdown()
    with pytest.raises(FileNotFoundError, match="does not exist"):
        start_graph({"skill_executor": {"policy_path": str(tmp_path / "missing.pt")}})


def test_a_failing_callback_holds_the_arm_and_is_reported(graph, monkeypatch):
    probe, monitor = graph.probe, graph.nodes["safety_monitor"]
    # Only this test's requests: an executor command stamped after one of them would make it out of order.
    probe.pub_skill.publish(float_array([]))
    graph.spin_until(lambda: graph.nodes["skill_executor"].executor_core.skill is None, 5, "the executor to stop")

    def broken(action):
        raise RuntimeError("prediction blew up")

    monkeypatch.setattr(monitor.monitor, "decide", broken)
    # Stamped as the executor stamps, with the state it answers (a later stamp would wait for its observation),
    # one the executor did not answer before it stopped.
    answered = graph.nodes["skill_executor"].answered
    answered_ns = stamp_ns(answered[0].header.stamp) if answered else 0
    graph.spin_until(lambda: (monitor.observed_ns or 0) > answered_ns, 5, "an observation not answered")
    request = probe.joy([0.5, 0, 0, 0, 0, 0])
    request.header.stamp.sec, request.header.stamp.nanosec = divmod(monitor.observed_ns, 1_000_000_000)
    probe.pub_request.publish(request)
    expect_rejection(graph, "safety_monitor", "on_request failed: RuntimeError: prediction blew up: holding the arm")
    graph.spin_until(lambda: probe.commands and np.allclose(probe.commands[-1].axes, 0.0), 5, "a hold after the failure")
    monkeypatch.undo()
    good = probe.joy([0.1, 0, 0, 0, 0, 0])  # the node is still running and deciding
    probe.pub_request.publish(good)
    graph.spin_until(lambda: any(c.header.stamp == good.header.stamp for c in probe.commands), 5, "the next request forwarded")


def test_a_policy_with_nan_weights_is_refused_at_load(tmp_path):
    import torch

    from slim_core.learning.policy import SkillPolicy

    state = SkillPolicy.untrained(seed=0).state_dict()
    state["actor"] = {k: v.clone().fill_(float("nan")) if "weight" in k else v for k, v in state["actor"].items()}
    torch.save(state, tmp_path / "nan.pt")
    with pytest.raises(ValueError, match=r"nan.pt: NaN or Inf in actor\.body\.0\.weight.*refusing to act with it"):
        start_graph({"skill_executor": {"policy_path": str(tmp_path / "nan.pt")}})
