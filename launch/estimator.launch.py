"""Start the flight_state_estimator node with a parameter file and the input remaps.

    ros2 launch flight_state_estimator estimator.launch.py \
        params_file:=/path/to/my_aircraft.yaml \
        imu_topic:=/ins/imu air_data_topic:=/adc/air_data \
        altitude_topic:=/adc/altitude attitude_topic:=/ins/attitude

Arguments (``ros2 launch flight_state_estimator estimator.launch.py --show-args``):

- ``params_file``: ROS 2 parameter file whose section is ``flight_state_estimator:``
  (default: the installed config/estimator.yaml, every parameter at its default).
- ``imu_topic``, ``air_data_topic``, ``altitude_topic``, ``attitude_topic``: the topics
  the node's inputs ``imu/data``, ``air_data``, ``altitude``, ``attitude`` are remapped
  to (default: those names, i.e. no remap).
- ``use_sim_time``: follow ``/clock`` (true for a bag played with ``--clock``).
"""

# ruff: noqa: I001  (this folder is named launch, so ruff takes the launch package for
# this repository's own and would sort it apart from launch.actions)
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = "flight_state_estimator"
NODE_NAME = "flight_state_estimator"  # the section name in the parameter files

# (launch argument, the node's input topic = its default, what it carries)
INPUTS = (
    ("imu_topic", "imu/data", "sensor_msgs/msg/Imu input"),
    ("air_data_topic", "air_data", "geometry_msgs/msg/Vector3Stamped input (V, alpha, beta)"),
    ("altitude_topic", "altitude", "geometry_msgs/msg/PointStamped input (pressure altitude)"),
    ("attitude_topic", "attitude", "geometry_msgs/msg/QuaternionStamped input"),
)


def generate_launch_description():
    default_params = os.path.join(
        get_package_share_directory(PACKAGE), "config", "estimator.yaml")
    arguments = [
        DeclareLaunchArgument(
            "params_file", default_value=default_params,
            description="ROS 2 parameter file with a 'flight_state_estimator:' section"),
        DeclareLaunchArgument(
            "use_sim_time", default_value="false",
            description="use /clock as the node's time (true when playing a bag with --clock)"),
    ]
    arguments += [
        DeclareLaunchArgument(arg, default_value=topic,
                              description=f"topic of the {text} (remapped from '{topic}')")
        for arg, topic, text in INPUTS
    ]
    node = Node(
        package=PACKAGE,
        executable="estimator_node",
        name=NODE_NAME,
        output="screen",
        emulate_tty=True,
        parameters=[
            LaunchConfiguration("params_file"),
            {"use_sim_time": ParameterValue(LaunchConfiguration("use_sim_time"),
                                            value_type=bool)},
        ],
        remappings=[(topic, LaunchConfiguration(arg)) for arg, topic, _ in INPUTS],
    )
    return LaunchDescription([*arguments, node])
