"""The network rule, checked from inside a process: ROS 2/DDS only in a loopback-only namespace.

DDS discovers peers by multicast; on a shared machine a stray participant would talk to
whatever listens on the real interfaces. ``scripts/netns-run`` starts a command in a fresh
network namespace holding only ``lo``; these checks let a process (test, node, benchmark)
verify that it is really confined before it initializes rclpy.

``/sys/class/net`` is not a reliable witness: sysfs shows the namespace of whoever mounted
it, so after ``unshare -n`` it still lists the host's interfaces. ``socket.if_nameindex``
asks the kernel about the calling process's own namespace.
"""

from __future__ import annotations

import fcntl
import os
import socket
import struct
import sys
from pathlib import Path

NETNS_RUN = Path(__file__).resolve().parents[2] / "scripts" / "netns-run"
# Set by a real ROS install (docker/, a robot) where DDS is meant to reach the network.
ALLOW_NETWORK_ENV = "SLIM_ALLOW_NETWORK"

_SIOCGIFFLAGS = 0x8913
_IFF_UP = 0x1


def interfaces() -> list[str]:
    """Names of the network interfaces of this process's network namespace."""
    return sorted(name for _, name in socket.if_nameindex())


def loopback_is_up() -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        request = struct.pack("256s", b"lo")
        flags = struct.unpack("H", fcntl.ioctl(sock.fileno(), _SIOCGIFFLAGS, request)[16:18])[0]
    return bool(flags & _IFF_UP)


def confinement_problems() -> list[str]:
    """Why this process may not start DDS here; empty when it is properly confined."""
    problems = []
    names = interfaces()
    if names != ["lo"]:
        problems.append(f"network namespace has interfaces {names}, expected only ['lo']")
    elif not loopback_is_up():
        problems.append("loopback interface 'lo' is down (run `ip link set lo up`)")
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        problems.append("ROS_AUTOMATIC_DISCOVERY_RANGE is not LOCALHOST")
    if not os.environ.get("ROS_DOMAIN_ID"):
        problems.append("ROS_DOMAIN_ID is not set")
    return problems


def is_confined() -> bool:
    return not confinement_problems()


def require_confinement(what: str = "this process") -> None:
    """Raise RuntimeError unless confined (or the network is explicitly allowed)."""
    if os.environ.get(ALLOW_NETWORK_ENV) == "1":
        return
    problems = confinement_problems()
    if problems:
        raise RuntimeError(
            f"refusing to start ROS 2 in {what}: " + "; ".join(problems)
            + f". Run it under `{NETNS_RUN} CMD ...` (or set {ALLOW_NETWORK_ENV}=1 on a real ROS host)."
        )


def reexec_confined(module: str = "slim_core.cli") -> None:
    """Unless already confined, replace this process by ``python -m module <same args>`` under netns-run.

    Commands that start a ROS graph (``slim ros run``, ``slim bench ros``) call this first, so
    the user types the plain command and the rule still holds.
    """
    if is_confined() or os.environ.get(ALLOW_NETWORK_ENV) == "1":
        return
    print(f"(re-running inside a loopback-only network namespace: {NETNS_RUN})", file=sys.stderr, flush=True)
    os.execv(str(NETNS_RUN), [str(NETNS_RUN), sys.executable, "-m", module, *sys.argv[1:]])
