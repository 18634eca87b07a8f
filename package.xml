<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>kinova_torque_ctrl</name>
  <version>0.1.0</version>
  <description>
    Torque control of a Kinova Gen3 7-DoF arm (Kortex or MuJoCo): task-space QP with inverse
    dynamics (ID), passivity-based feedback (PF) or momentum-residual compensation (ET).
  </description>
  <maintainer email="dev@kinova-torque-ctrl.invalid">kinova_torque_ctrl developers</maintainer>
  <license>BSD-3-Clause</license>

  <!-- Every module the package imports at run time is here (test/package/test_package_xml.py walks
       the imports and fails on one that is not). `rosdep install` of the workspace's src
       installs all of them but the pip-only ones below; the keys were checked against
       rosdistro's rosdep/python.yaml and jazzy/distribution.yaml (2026-08). -->

  <!-- ROS 2 packages: the client library, the messages the nodes publish and take, the
       launch files' own -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosidl_parser</exec_depend>  <!-- bag/cdr.py: the message definitions -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- The graph's QoS and the two-host set-up are Fast DDS's (config/fastdds_*.xml) -->
  <exec_depend>rmw_fastrtps_cpp</exec_depend>

  <!-- Pinocchio is a ROS package in Jazzy (ros-jazzy-pinocchio, with its Python module) -->
  <exec_depend>pinocchio</exec_depend>

  <!-- Python libraries with rosdep keys (MuJoCo's is a pip key: rosdep runs pip for it) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-mujoco-pip</exec_depend>

  <!-- No rosdep key (none in rosdistro's python.yaml or base.yaml; numba: none at the pinned
       version): pip installs these, as the README says (`pip install osqp==1.1.3 mcap==1.6.0
       numba==0.68.1 llvmlite==0.50.0`, and dask for `ktc sweep`, the versions of
       requirements.txt). One line a module, read by test/package/test_package_xml.py:
       pip-only: osqp (osqp)
       pip-only: mcap (mcap)
       pip-only: zstandard (zstandard, installed with mcap)
       pip-only: lz4 (lz4, installed with mcap)
       pip-only: kortex_api (kortex_api: Kinova's wheel, not on PyPI; the real arm only,
         README "Kinova's Python API")
       pip-only: dask (dask, with distributed: `ktc sweep` on a Dask scheduler only)
       pip-only: distributed (distributed: Dask's scheduler client and its address parser,
         `ktc sweep` on a Dask scheduler only)
       pip-only: numba (numba: the compiled controller tick, at the pinned version this
         numpy needs)
       pip-only: llvmlite (llvmlite: numba's compiler, pinned with it)
       A module imported only under `except ImportError` (a feature that says what to
       install when it is missing) may have a line like these with "optional" in place of
       "pip-only".
  -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-catkin-pkg</test_depend>  <!-- test_package_xml.py parses this file -->
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>
  <test_depend>mcap-ros2-support</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
