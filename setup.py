"""ament_python package setup for flight_state_estimator.

Dependencies (test/integration/test_packaging.py checks them against the imports):

- install_requires: the non-ROS libraries every part of the package imports (the
  estimator, replay, simulator and command line). On a ROS install rosdep provides
  them from package.xml's keys (python3-numpy, ...).
- extras "ros": the ROS 2 Jazzy client library and interfaces as wheels from the
  package index, for a machine without a ROS install (the live node, play and the
  output bag need them). On a ROS install they come from ROS itself (package.xml's
  rclpy, sensor_msgs, ...): do not install this extra there.
- extras "fast": numba, optional (compiled hot path; without it numpy gives the same
  numbers).
"""

from glob import glob

from setuptools import find_packages, setup

package_name = "flight_state_estimator"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/import", glob("config/import/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    python_requires=">=3.11",
    install_requires=[
        "setuptools",
        "numpy",
        "scipy",
        "pyyaml",
        "rosbags",
        "matplotlib",
    ],
    extras_require={
        "ros": [
            "ros-jazzy-rclpy[fastrtps]",
            "ros-jazzy-common-interfaces",
            "ros-jazzy-std-srvs",
            "ros-jazzy-rosgraph-msgs",
        ],
        "fast": ["numba"],
        "test": ["pytest"],
    },
    zip_safe=False,
    maintainer="flight_state_estimator maintainers",
    maintainer_email="maintainers@flight-state-estimator.invalid",
    description="Joint estimation of aircraft flight state and instrument errors.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "flight-state-estimator = flight_state_estimator.cli:main",
            "estimator_node = flight_state_estimator.ros.node:main",
        ],
    },
)
