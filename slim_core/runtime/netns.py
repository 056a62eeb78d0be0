"""The network rule, checked from inside a process: ROS 2/DDS only in a loopback-only namespace.

DDS discovers peers by multicast; on a shared machine a stray participant would talk to
whatever listens on the real interfaces. ``scripts/netns-run`` starts a command in a fresh
network namespace holding only ``lo``; these checks let a process (test, node, benchmark)
verify that it is really confined before it initializes rclpy.

A graph that a second terminal must reach (``slim ros run``, then ``slim ros send``) lives in a
*named* namespace instead (``ip netns add slim``, only ``lo``, brought up): every command that
names it enters the same loopback. Nothing in it can reach another interface either.

``/sys/class/net`` is not a reliable witness: sysfs shows the namespace of whoever mounted
it, so after ``unshare -n`` it still lists the host's interfaces. ``socket.if_nameindex``
asks the kernel about the calling process's own namespace.
"""

from __future__ import annotations

import fcntl
import os
import socket
import struct
import subprocess
import sys
from pathlib import Path

NETNS_RUN = Path(__file__).resolve().parents[2] / "scripts" / "netns-run"
# Set by a real ROS install (docker/, a robot) where DDS is meant to reach the network.
ALLOW_NETWORK_ENV = "SLIM_ALLOW_NETWORK"
# The named namespace `slim ros run` starts its graph in and `slim ros send` joins.
DEFAULT_NAMESPACE = "slim"
NAMED_NAMESPACES = Path("/run/netns")
DEFAULT_DOMAIN_ID = "42"  # the same default as scripts/netns-run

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


def ensure_named_namespace(name: str) -> Path:
    """Create the named namespace ``name`` if needed, bring its loopback up, check it holds only ``lo``.

    Returns its path (/run/netns/NAME). RuntimeError if it cannot be made or holds another interface.
    """
    if not name or "/" in name or name.startswith("."):
        raise RuntimeError(f"invalid network namespace name {name!r}")
    path = NAMED_NAMESPACES / name
    steps = ([] if path.exists() else [["ip", "netns", "add", name]]) + [["ip", "-n", name, "link", "set", "lo", "up"]]
    for step in steps:
        done = subprocess.run(step, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"`{' '.join(step)}` failed: {done.stderr.strip() or done.returncode} (needs root)")
    listed = subprocess.run(["ip", "-n", name, "-o", "link", "show"], capture_output=True, text=True, check=True).stdout
    names = sorted(line.split(":")[1].strip().split("@")[0] for line in listed.splitlines() if line.strip())
    if names != ["lo"]:
        raise RuntimeError(f"network namespace {name!r} has interfaces {names}; slim only runs where there is just 'lo'")
    return path


def reexec_confined(module: str = "slim_core.cli", namespace: str | None = None) -> None:
    """Unless already confined, replace this process by ``python -m module <same args>`` confined.

    ``namespace`` None: a fresh namespace of its own (scripts/netns-run), gone when the command
    ends. A name: the shared named namespace, so commands in other terminals can join the graph.
    Commands that start or talk to a ROS graph call this first, so the user types the plain
    command and the rule still holds. Already confined (a test, a netns-run shell): nothing to do.
    """
    if is_confined() or os.environ.get(ALLOW_NETWORK_ENV) == "1":
        return
    command = [sys.executable, "-m", module, *sys.argv[1:]]
    if namespace is None:
        print(f"(re-running inside a loopback-only network namespace: {NETNS_RUN})", file=sys.stderr, flush=True)
        os.execv(str(NETNS_RUN), [str(NETNS_RUN), *command])
    try:
        path = ensure_named_namespace(namespace)
    except RuntimeError as error:
        raise SystemExit(f"slim: {error}") from None
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", DEFAULT_DOMAIN_ID)
    os.execvpe("nsenter", ["nsenter", f"--net={path}", "--", *command], env)
