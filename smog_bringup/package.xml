<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>smog_bringup</name>
  <version>0.1.0</version>
  <description>What runs the smog mission rather than decides it: the launch file and node configurations, a runner for the YAML launch file where ros2 launch is missing, the MCAP recorder, the demo and its report, the standard-message views (RViz, Foxglove).</description>
  <maintainer email="smog-maintainers@example.org">smog maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>smog_msgs</exec_depend>
  <exec_depend>smog_common</exec_depend>
  <exec_depend>smog_drone_sim</exec_depend>
  <exec_depend>smog_assimilator</exec_depend>
  <exec_depend>smog_planner</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
