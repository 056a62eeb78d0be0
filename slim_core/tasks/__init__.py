"""What a goal is, for the skills' downstream half (the paper's Section IV-D/E).

* ``position``: position matching (goal sampling over the reachable area, 5 cm success) and
  the validation every goal position goes through;
* ``orientation``: orientation matching (the cube's 24 rotational symmetries, 20 degree success);
* ``trajectories``: the six five-point trajectories of Table I (``trajectories.json``);
* ``arrangements``: the three-cube Line and Pyramid of Table I.

Plain numpy: tasks/ imports neither learning/ nor ROS. The safety indicator is not a task
term: every goal rollout records I(s) from the world and reports the safety rate beside
the task's own success (``slim_core.control.rollout``, ``slim_core.metrics``).
"""
