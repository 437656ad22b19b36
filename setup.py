"""ament_python package setup for flight_state_estimator."""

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
    ],
    install_requires=["setuptools", "numpy", "pyyaml", "rosbags"],
    zip_safe=True,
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
