"""ament_python build of the slim_ros package (colcon build); the pip build lives in ../pyproject.toml."""

from glob import glob

from setuptools import setup

PACKAGE = "slim_ros"
NODES = ("panda_sim", "skill_executor", "safety_monitor", "hrl_controller", "waypoint_planner", "recorder")

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="slim developers",
    maintainer_email="slim-dev@example.com",
    description="SLIM skill runtime nodes",
    license="Apache-2.0",
    entry_points={"console_scripts": [f"{node} = {PACKAGE}.{node}:main" for node in NODES]},
)
