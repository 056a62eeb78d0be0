# Parameters of the slim graph (ros2 launch slim_ros skills_launch.py / slim ros run).
# Every parameter is declared with a description in its node: `ros2 param describe /panda_sim control_hz`.
panda_sim:
  ros__parameters:
    control_hz: 20.0
    real_time_factor: 1.0       # 0 = unthrottled: step as soon as the graph answers (deterministic: lockstep)
    n_cubes: 1
    seed: 0
    episode_steps: 0            # 0 = no time limit: the world resets only on /slim/reset or a cube off the table
    publish_clock: false        # true: stamps in simulated time; give the other nodes use_sim_time: true
    command_frames: ["world"]
    command_max_age_s: 0.25
    lockstep: false             # true: step only on the answer to the current state (needs publish_clock; see README)
    stats_path: ""

skill_executor:
  ros__parameters:
    policy_path: ""             # empty = policies/slim/policy.pt (untrained, loudly logged, if missing)
    initial_skill: [0.0]        # [0.0] = wait for /slim/skill
    deterministic: true
    act_ahead: true             # compute the next command while the robot steps (README, ROS *Speed*)
    control_hz: 20.0
    torch_threads: 1
    frame_id: "world"
    lockstep: false             # true: answer each observation after hrl_controller's verdict on it
    stats_path: ""

safety_monitor:
  ros__parameters:
    control_hz: 20.0
    command_timeout_s: 0.25
    command_max_age_s: 0.25
    command_frames: ["world"]
    clamp_levels: 11
    judge_ahead: true           # judge the executor's next command while the robot steps (README, ROS *Speed*)
    policy_path: ""             # the skill_executor's policy (judging ahead); empty = policies/slim/policy.pt
    initial_skill: [0.0]        # the skill_executor's initial_skill (judging ahead before /slim/skill sends one)
    lockstep: false             # true: judge each request against its own observation, no watchdog holds
    stats_path: ""

hrl_controller:
  ros__parameters:
    controller: "zero_shot"     # zero_shot (z from the skill policy's phi) | hrl (trained high-level policy)
    hrl_policy_path: ""
    policy_path: ""             # empty = policies/slim/policy.pt
    task: "position"            # position | orientation
    steps_per_selection: 25     # K: control steps between skill choices
    control_hz: 20.0
    goal_timeout_s: 0.0         # 0 = a goal never times out (the planner times out waypoints)
    frames: ["world"]
    max_age_s: 2.0
    torch_threads: 1
    lockstep: false             # true: answer each observation after waypoint_planner's verdict on it
    stats_path: ""

waypoint_planner:
  ros__parameters:
    control_hz: 20.0
    waypoint_timeout_s: 5.0     # simulated seconds per waypoint before it is missed
    stop_on_miss: false
    success_distance: 0.05
    frames: ["world"]
    max_age_s: 2.0

recorder:
  ros__parameters:
    output_dir: ""              # empty = a new runs/ros_bag_<date-time> each launch (a bag folder is never reused)
