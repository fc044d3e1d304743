<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>facecap_animator</name>
  <version>0.1.0</version>
  <description>facecap animation stage: generic face model in 11 regions deformed by radial-basis scattered-data interpolation (paper section 5).</description>
  <maintainer email="maintainers@facecap.dev">facecap maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>facecap_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
