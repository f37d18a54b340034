<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bhr_imitation</name>
  <version>0.1.0</version>
  <description>BVH motion capture parsing and forward kinematics, retargeting, the imitator node and DTW scoring.</description>
  <maintainer email="bhr@example.org">BHR developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>bhr_driver</exec_depend>
  <exec_depend>bhr_learning</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- From PyPI (no rosdep key), pinned in bhr_ws/requirements.txt: dtaidistance (exact DTW in C). -->

  <test_depend>python3-pytest</test_depend>
  <!-- From PyPI, pinned in bhr_ws/requirements.txt: bvhio (the independent BVH implementation in the tests). -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
