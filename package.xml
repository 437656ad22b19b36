<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flight_state_estimator</name>
  <version>0.1.0</version>
  <description>Joint estimation of aircraft flight state and instrument errors (accelerometer, gyro, air data and attitude biases and scale factors), live as a ROS 2 node and offline from bags.</description>
  <maintainer email="maintainers@flight-state-estimator.invalid">flight_state_estimator maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every runtime import of the package is declared here (ROS packages and rosdep
       keys) and the non-ROS ones also in setup.py install_requires;
       test/integration/test_packaging.py fails on an import that is not. -->

  <!-- ROS client library and interfaces (the live node, play, the output bag) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>

  <!-- launch/estimator.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <!-- Python libraries (rosdep keys) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- rosbags (bag reading and writing) is not packaged by the distributions: this
       rosdep key installs it with pip. -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- numba is optional (a faster hot path; without it, or with FSE_NO_NUMBA=1, the
       same numbers come from numpy), so it is not required here. To have it:
       apt install python3-numba, or pip install numba. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
