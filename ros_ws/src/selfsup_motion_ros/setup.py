"""Workspace entry for the selfsup_motion_ros Python package (a link to the repository's package directory)."""

from pathlib import Path

from setuptools import find_packages, setup

setup(
    name="selfsup_motion_ros",
    version="0.1.0",
    packages=find_packages(include=["selfsup_motion_ros", "selfsup_motion_ros.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/selfsup_motion_ros"]),
        ("share/selfsup_motion_ros", ["package.xml"]),
        # `ros2 launch selfsup_motion_ros online.launch.yaml` and the params file it names (launch/ and config/ are
        # links to the repository's).
        ("share/selfsup_motion_ros/launch", sorted(str(p) for p in Path("launch").glob("*.launch.yaml"))),
        ("share/selfsup_motion_ros/config", sorted(str(p) for p in Path("config").glob("*.yaml"))),
        ("share/selfsup_motion_ros/config/presets", sorted(str(p) for p in Path("config/presets").glob("*.yaml"))),
        ("share/selfsup_motion_ros/config/fastdds", sorted(str(p) for p in Path("config/fastdds").glob("*.xml"))),
    ],
    # `ros2 run selfsup_motion_ros <node> --ros-args ...`: plain scripts (setup.cfg puts them in
    # lib/selfsup_motion_ros/), not entry points, which would be looked up in the pip-installed distribution of the
    # same name that does not declare them.
    scripts=[f"executables/{node}" for node in ("predictor", "labeler", "trainer", "recorder", "bag_player")],
    entry_points={"console_scripts": ["selfsup-motion = selfsup_motion_ros.cli:main"]},
)
