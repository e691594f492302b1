<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vehicle_sysid</name>
  <version>0.1.0</version>
  <description>Identification of an underwater vehicle's pitch-plane hydrodynamic coefficients, on board from live topics and offline from logs.</description>
  <maintainer email="dev@vehicle-sysid.org">vehicle_sysid developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>vehicle_sysid_msgs</exec_depend>
  <!-- the launch file, and `ros2 launch` itself -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- rosbags and mcap (bag replay and the recorder), dask, distributed and pyarrow (vehicle-sysid batch)
       have no rosdep keys we could rely on: requirements.txt installs them from PyPI -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- also from PyPI, no rosdep keys: pytest-rerunfailures, atheris (requirements-test.txt); the
       ros2cli tests need ros2cli, ros2run, ros2topic, ros2param and ros2pkg -->
  <test_depend>ros2cli</test_depend>
  <test_depend>ros2run</test_depend>
  <test_depend>ros2topic</test_depend>
  <test_depend>ros2param</test_depend>
  <test_depend>ros2pkg</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
