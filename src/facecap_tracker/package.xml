<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>facecap_tracker</name>
  <version>0.1.0</version>
  <description>facecap 2D stage: frame sources (V4L2 device, video file, image folder, MCAP bag) and per-marker adaptive Kalman tracking (paper section 3).</description>
  <maintainer email="maintainers@facecap.dev">facecap maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>facecap_common</exec_depend>
  <exec_depend>facecap_geometry</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-filterpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
