<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bhr_learning</name>
  <version>0.1.0</version>
  <description>Motor babbling and self-exploration, the experience recorder, datasets from bags, and the learners (k-means/silhouette, SOM, LVQ, PONNET).</description>
  <maintainer email="bhr@example.org">BHR developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>bhr_driver</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!-- Recorder, bag replay and datasets (bags.py, recorder_node.py, player.py, datasets.py); stage 2's
       limits.yaml and limit_points.yaml. -->
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <!-- Not rosdep keys (pip, pinned in bhr_ws/requirements.txt): rosbags (rosbag2 reading, CDR, the
       ROS 2 Jazzy type store; it brings backports.zstd and lz4 for compressed MCAP chunks); the
       mcap package is used by the tests only, as an independent reader. No rosbag2_py is needed.
       torch==2.13.0 (PONNET; the CPU wheel), safetensors (PONNET weights without pickle), MiniSom
       (the SOM reference in tests and the benchmark). -->

  <test_depend>python3-pytest</test_depend>
  <!-- test only, pip: mcap (independent MCAP reader with CRC checks) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
