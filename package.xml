<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>perception_nodes</name>
  <version>0.1.0</version>
  <description>roadsense: camera-only driver-assistance perception (lanes, objects, signs, lights, depth, distance, HUD) as a ROS 2 node graph.</description>
  <maintainer email="maintainers@roadsense.dev">roadsense maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- every dependency the package imports: test/test_package_metadata.py checks this list -->
  <depend>rclpy</depend>
  <depend>rcl_interfaces</depend>
  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>rosgraph_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>lifecycle_msgs</depend>
  <depend>perception_msgs</depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- torch: rosdep's python3-torch where the platform has it; else `pip install torch` (setup.py lists it) -->
  <exec_depend>python3-torch</exec_depend>
  <!-- rosbags, mcap, foxglove-sdk (nodes/foxglove_node.py), onnxruntime and openvino (inference/) have no rosdep keys: pip install them
       (setup.py's install_requires, pinned in requirements/pins.txt) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
