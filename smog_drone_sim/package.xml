<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>smog_drone_sim</name>
  <version>0.1.0</version>
  <description>The world of smog: steady Gaussian-plume fields and scenario files, background (simulation) errors and the mission fields they make, drone kinematics and flight budget, the simulated drone node, the MAVLink bridge node for ArduPilot vehicles and the SITL starter.</description>
  <maintainer email="smog-maintainers@example.org">smog maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>smog_msgs</exec_depend>
  <exec_depend>smog_common</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-pymavlink</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
