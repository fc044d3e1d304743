<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>facecap_sim</name>
  <version>0.1.0</version>
  <description>facecap synthetic mirror rig (pure numpy/OpenCV, no rclpy): parameterised camera, mirrors and head with the paper's marker set, speech-like motion, camera artefacts and ground truth; the test bed of every stage.</description>
  <maintainer email="maintainers@facecap.dev">facecap maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>facecap_common</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
