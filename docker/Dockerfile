# The slim skill runtime on ROS 2 Jazzy: the colcon-built slim_ros package plus slim_core from pip.
#
#   docker build -f docker/Dockerfile -t slim-ros .          (from the repository root)
#   docker run --rm -it slim-ros                              (the graph: ros2 launch slim_ros skills_launch.py)
#   docker compose -f docker/compose.yaml up                  (one container per node)
FROM ros:jazzy

ENV DEBIAN_FRONTEND=noninteractive \
    PIP_NO_CACHE_DIR=1 \
    PIP_BREAK_SYSTEM_PACKAGES=1 \
    ROS_DOMAIN_ID=42 \
    # A real ROS host: DDS is meant to reach the container's network (see slim_core/runtime/netns.py).
    SLIM_ALLOW_NETWORK=1

RUN apt-get update \
    && apt-get install -y --no-install-recommends python3-pip ros-jazzy-launch-ros \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /ws
COPY pyproject.toml README.md src/slim/
COPY slim_core src/slim/slim_core
COPY slim_ros src/slim/slim_ros
COPY msgs_schemas src/slim/msgs_schemas
COPY policies src/slim/policies

# slim_core and its dependencies (CPU torch first, so nothing pulls a CUDA build). rclpy and the
# message packages come from /opt/ros, hence no [ros] extra. Editable, so slim_core finds
# msgs_schemas/ and policies/ next to it.
RUN pip3 install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu \
    && pip3 install -e src/slim

RUN . /opt/ros/jazzy/setup.sh \
    && colcon build --base-paths src/slim/slim_ros --event-handlers console_direct+

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "launch", "slim_ros", "skills_launch.py"]
