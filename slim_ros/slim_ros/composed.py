"""Several slim nodes in one process: ``python -m slim_ros.composed skill_executor safety_monitor [--ros-args ...]``.

Messages between nodes of one process skip the cross-process wake-up (rclpy still goes
through DDS), which takes about a millisecond off the executor -> monitor hop on 2 cores.
"""

from __future__ import annotations

import importlib
import sys

from slim_ros.plumbing import run

NODE_CLASSES = {
    "panda_sim": ("slim_ros.panda_sim", "PandaSim"),
    "skill_executor": ("slim_ros.skill_executor", "SkillExecutorNode"),
    "safety_monitor": ("slim_ros.safety_monitor", "SafetyMonitorNode"),
    "hrl_controller": ("slim_ros.hrl_controller", "HrlControllerNode"),
    "waypoint_planner": ("slim_ros.waypoint_planner", "WaypointPlannerNode"),
    "recorder": ("slim_ros.recorder", "Recorder"),
}


def main(args: list[str] | None = None) -> int:
    args = list(sys.argv if args is None else args)
    split = args.index("--ros-args") if "--ros-args" in args else len(args)
    names, ros_args = args[1:split], args[split:]
    unknown = [n for n in names if n not in NODE_CLASSES]
    if not names or unknown:
        print(f"usage: python -m slim_ros.composed NODE... [--ros-args ...]; nodes: {', '.join(NODE_CLASSES)}"
              + (f" (unknown: {unknown})" if unknown else ""), file=sys.stderr)
        return 2
    classes = tuple(getattr(importlib.import_module(mod), cls) for mod, cls in (NODE_CLASSES[n] for n in names))
    return run(classes, [args[0], *ros_args])


if __name__ == "__main__":
    sys.exit(main())
