# One container per slim node on a shared network (DDS discovery between containers).
#   docker compose -f docker/compose.yaml up --build
# Send a skill from any container on the network:
#   docker compose -f docker/compose.yaml exec skill_executor \
#     ros2 topic pub --once /slim/skill std_msgs/msg/Float64MultiArray "{data: [1, 0, 0, 0, 0, 0]}"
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
  recorder:
    <<: *node
    command: ros2 run slim_ros recorder --ros-args --params-file /ws/install/slim_ros/share/slim_ros/config/slim_ros.yaml -p output_dir:=/bags/slim_run
    volumes:
      - ./bags:/bags

networks:
  slim: {}
