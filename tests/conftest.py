"""Test-suite wide rules.

The network rule, enforced: a test marked ``ros`` (it starts rclpy/DDS, in-process or as
a child process) fails with a clear message unless pytest itself runs inside a
loopback-only network namespace with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a fixed
ROS_DOMAIN_ID (``bash scripts/test.sh`` runs pytest through ``scripts/netns-run``).
ROS logs go to a temporary folder instead of ~/.ros.
"""

from __future__ import annotations

import os
import tempfile

import pytest

from slim_core.runtime.netns import NETNS_RUN, confinement_problems


def pytest_configure(config: pytest.Config) -> None:
    if "ROS_HOME" not in os.environ:
        os.environ["ROS_HOME"] = tempfile.mkdtemp(prefix="slim-ros-home-")
    os.environ.setdefault("ROS_LOG_DIR", os.path.join(os.environ["ROS_HOME"], "log"))


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("ros") is None:
        return
    problems = confinement_problems()
    if problems:
        pytest.fail(
            "ROS test refused outside a loopback-only network namespace: " + "; ".join(problems)
            + f". Run the suite with `bash scripts/test.sh` or `{NETNS_RUN} python -m pytest ...`.",
            pytrace=False,
        )
