<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>iocs_bringup</name>
  <version>0.1.0</version>
  <description>Orchestrator (the iocs command), recorder and run monitor of the IOCS system.</description>
  <maintainer email="maintainers@iocs.example.org">iocs maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- nav_msgs, diagnostic_msgs: the recorder imports the types it records by name -->
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>iocs_msgs</exec_depend>
  <exec_depend>iocs_agent</exec_depend>
  <exec_depend>iocs_sim</exec_depend>
  <exec_depend>iocs_vision</exec_depend>
  <exec_depend>epuck_bridge</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-mcap-ros2-support-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
