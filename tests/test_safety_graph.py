"""The simulator on its own, in the loopback namespace: it keeps its rate and guards its resets."""

from __future__ import annotations

import numpy as np
import pytest
from std_msgs.msg import Int64

from ros_support import start_graph

pytestmark = pytest.mark.ros


def step_rate(graph, seconds: float) -> float:
    loop = graph.nodes["panda_sim"].loop
    graph.spin_for(0.5)  # discovery and the first steps
    loop.restart_stats()
    graph.spin_for(seconds)
    times = np.asarray(loop.stats.step_times)
    return (len(times) - 1) / (times[-1] - times[0])


@pytest.mark.parametrize(("real_time_factor", "expected_hz"), [(1.0, 20.0), (2.0, 40.0)])
def test_the_simulator_alone_holds_its_rate(real_time_factor, expected_hz):
    # Before: 10 Hz asked for 20, 13 Hz at real_time_factor 2 (each step waited for an answer nobody sends).
    graph = start_graph({"panda_sim": {"real_time_factor": real_time_factor}})
    try:
        assert step_rate(graph, 2.0) > 0.7 * expected_hz
    finally:
        graph.shutdown()


def test_resets_are_validated_and_rate_limited():
    graph = start_graph({"panda_sim": {"real_time_factor": 1.0, "reset_min_interval_s": 1.0}})
    try:
        probe, sim = graph.probe, graph.nodes["panda_sim"]
        graph.spin_until(lambda: probe.pub_reset.get_subscription_count() >= 1, 10, "the simulator on /slim/reset")
        resets = []
        reset = sim.loop.reset
        sim.loop.reset = lambda seed: (resets.append(seed), reset(seed))[1]
        probe.pub_reset.publish(Int64(data=-5))
        graph.spin_until(lambda: any("reset seed must be >= 0" in m for m in probe.statuses("panda_sim")), 5, "the bad seed refused")
        for seed in range(7, 47):  # 40 resets as fast as they go out
            probe.pub_reset.publish(Int64(data=seed))
        graph.spin_until(lambda: any("at most one per 1 s" in m for m in probe.statuses("panda_sim")), 5, "the flood refused")
        graph.spin_for(0.3)
        assert len(resets) == 1  # the first to arrive (the topic keeps the last 10 of a burst)
    finally:
        graph.shutdown()
