# One container per slim node on a shared network (DDS discovery between containers).
#   docker compose -f docker/compose.yaml up --build
# Send a skill, or waypoints for the planner, from any container on the network:
#   docker compose -f docker/compose.yaml exec skill_executor \
#     ros2 topic pub --once /slim/skill std_msgs/msg/Float64MultiArray "{data: [1, 0, 0, 0, 0, 0]}"
#   docker compose -f docker/compose.yaml exec waypoint_planner \
#     ros2 topic pub --once /slim/waypoints nav_msgs/msg/Path "{header: {frame_id: world}, poses: [{pose: {position: {x: 0.5, y: 0.0, z: 0.025}}}]}"
x-node: &node
  image: slim-ros
  build:
    context: ..
    dockerfile: docker/Dockerfile
  environment:
    ROS_DOMAIN_ID: "42"
  networks: [slim]
  init: true

services:
  panda_sim:
    <<: *node
    command: ros2 run slim_ros panda_sim --ros-args --params-file /ws/install/slim_ros/share/slim_ros/config/slim_ros.yaml
  skill_executor:
    <<: *node
    command: ros2 run slim_ros skill_executor --ros-args --params-file /ws/install/slim_ros/share/slim_ros/config/slim_ros.yaml
  safety_monitor:
    <<: *node
    command: ros2 run slim_ros safety_monitor --ros-args --params-file /ws/install/slim_ros/share/slim_ros/config/slim_ros.yaml
  hrl_controller:
    <<: *node
    command: ros2 run slim_ros hrl_controller --ros-args --params-file /ws/install/slim_ros/share/slim_ros/config/slim_ros.yaml
  waypoint_planner:
    <<: *node
    command: ros2 run slim_ros waypoint_planner --ros-args --params-file /ws/install/slim_ros/share/slim_ros/config/slim_ros.yaml
  recorder:
    <<: *node
    command: ros2 run slim_ros recorder --ros-args --params-file /ws/install/slim_ros/share/slim_ros/config/slim_ros.yaml -p output_dir:=/bags/slim_run
    volumes:
      - ./bags:/bags

networks:
  slim: {}
