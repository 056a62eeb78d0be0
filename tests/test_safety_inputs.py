"""What the simulator and the monitor accept, without ROS: one trusted, ordered, fresh source per
topic, rate-limited resets, skills of any finite size."""

from __future__ import annotations

import numpy as np
import pytest

from slim_core.runtime.validation import (
    InvalidMessage,
    Publisher,
    RateLimit,
    StampOrder,
    StampPolicy,
    TrustedSource,
    validate_reset_seed,
    validate_skill,
)

NOW = 1_000_000_000_000
MONITOR = Publisher("/", "safety_monitor", b"\x01")
ROGUE = Publisher("/", "probe", b"\x02")


@pytest.fixture()
def source():
    return TrustedSource("/slim/arm_command", Publisher("/", "safety_monitor"), StampPolicy(max_age_s=0.25, max_future_s=0.05))


def test_messages_from_the_trusted_node_pass_in_order(source):
    for k in range(1, 4):
        source.admit([MONITOR], 1, NOW + k, NOW + 10)


@pytest.mark.parametrize(("publishers", "matched", "reason"), [
    ([MONITOR, ROGUE], 2, "publishers other than /safety_monitor: /probe"),
    ([ROGUE], 1, "publishers other than /safety_monitor: /probe"),
    ([MONITOR], 2, "2 matched publisher(s) and the graph names 1"),  # matched before the graph named it
    ([MONITOR, MONITOR], 2, "2 matched publisher(s) and the graph names 2"),  # a second node under the same name
    ([], 0, "0 matched publisher(s)"),
])
def test_a_topic_with_anyone_else_on_it_is_refused(source, publishers, matched, reason):
    with pytest.raises(InvalidMessage, match=reason.replace("(", r"\(").replace(")", r"\)")):
        source.admit(publishers, matched, NOW, NOW)


def test_replayed_reordered_stale_and_future_messages_are_refused(source):
    source.admit([MONITOR], 1, NOW, NOW)
    with pytest.raises(InvalidMessage, match="out of order or replayed"):
        source.admit([MONITOR], 1, NOW, NOW + 2)  # the same stamp again
    with pytest.raises(InvalidMessage, match="out of order or replayed"):
        source.admit([MONITOR], 1, NOW - 1, NOW)  # stamps going backwards
    with pytest.raises(InvalidMessage, match="stale: stamped 300 ms ago"):
        source.admit([MONITOR], 1, NOW - 300_000_000, NOW)
    with pytest.raises(InvalidMessage, match="100 ms in the future"):
        source.admit([MONITOR], 1, NOW + 100_000_000, NOW)
    source.admit([MONITOR], 1, NOW + 1, NOW + 1)


def test_a_restarted_trusted_node_starts_its_stamps_over(source):
    source.admit([MONITOR], 1, NOW + 100, NOW + 100)
    with pytest.raises(InvalidMessage, match="out of order or replayed"):
        source.admit([MONITOR], 1, NOW + 1, NOW + 100)
    restarted = Publisher("/", "safety_monitor", b"\x03")
    source.admit([restarted], 1, NOW + 1, NOW + 100)


def test_stamps_must_increase():
    order = StampOrder("arm command request")
    order.check(10)
    with pytest.raises(InvalidMessage, match="out of order or replayed"):
        order.check(10)
    order.check(11)


def test_stamps_of_one_state_may_repeat_but_never_go_back():
    """The simulator's commands: a hold and a command for the same state share its stamp."""
    order = StampOrder("message on /slim/arm_command", repeats=True)
    order.check(10)
    order.check(10)
    with pytest.raises(InvalidMessage, match="out of order or replayed"):
        order.check(9)
    order.check(11)


def test_resets_are_validated_and_rate_limited():
    assert validate_reset_seed(7) == 7 and validate_reset_seed(0) == 0
    assert validate_reset_seed(-1) is None  # the world's own next seed
    with pytest.raises(InvalidMessage, match="reset seed must be >= 0"):
        validate_reset_seed(-5)
    limit = RateLimit(1.0, "reset")
    limit.check(NOW)
    with pytest.raises(InvalidMessage, match="too soon after the last one"):
        limit.check(NOW + 10_000_000)
    limit.check(NOW + 1_000_000_000)


def test_a_huge_skill_vector_is_normalized_not_zeroed():
    np.testing.assert_allclose(validate_skill([1e200, 0, 0, 0, 0, 0]), [1, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(validate_skill([1e308, -1e308, 0, 0, 0, 0]), [0.5**0.5, -(0.5**0.5), 0, 0, 0, 0])
    np.testing.assert_allclose(validate_skill([3e-5, 4e-5, 0, 0, 0, 0]), [0.6, 0.8, 0, 0, 0, 0])
