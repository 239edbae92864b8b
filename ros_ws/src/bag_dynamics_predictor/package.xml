<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bag_dynamics_predictor</name>
  <version>0.2.0</version>
  <description>
    Predicts how a deformable bag and rigid spheres move under a planned action
    (graph-network APM / PPM / mixed-horizon models exported as TorchScript),
    from keypoint and sphere point clouds, as topics and a rollout service.
  </description>
  <maintainer email="bag-dynamics@example.org">bag_dynamics maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>bag_dynamics_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <!-- The nodes' third-party imports, as rosdep keys (rosdistro's rosdep/python.yaml; on Ubuntu
       24.04 python3-torch is the apt build, the README says how a venv takes the CPU wheel instead). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- Also needs the pip package bag-dynamics-training (../../../training):
       the shared point-cloud and scene conventions, and the model bundles. -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
