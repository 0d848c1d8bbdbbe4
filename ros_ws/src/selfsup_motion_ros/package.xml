<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>selfsup_motion_ros</name>
  <version>0.1.0</version>
  <description>Self-supervised BEV motion prediction: the Python package (core, adapters, nodes, CLI) in the workspace.</description>
  <maintainer email="maintainers@selfsup-motion-ros.dev">selfsup-motion-ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>selfsup_motion_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- ros2 launch selfsup_motion_ros online.launch.yaml -->
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>launch_yaml</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- Python dependencies by rosdep key (pyproject.toml pins the versions this project is tested with). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-skimage</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-torchvision</exec_depend>
  <!-- onnxruntime, onnx, rosbags and mcap have no rosdep key in rosdistro: pip install -r requirements.lock. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
