<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ledyn_ros</name>
  <version>0.1.0</version>
  <description>
    Lagrange-Euler inverse dynamics (Zomaya &amp; Morris 1988) for serial arms: feed-forward torques
    split into inertial, Coriolis/centripetal and gravity parts, MCAP recording, the report's
    error tables, Rerun plots and a simulated arm.
  </description>
  <maintainer email="ledyn@example.com">ledyn_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>

  <!-- Python: setup.py INSTALL_REQUIRES, with these rosdep keys (-pip keys install from PyPI). rosdep
       has no key for mcap and zstandard: they come with `pip install` of this package. -->
  <exec_depend>python3-lxml</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-psutil</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-yourdfpy-pip</exec_depend>

  <!-- Optional, setup.py EXTRAS (pip install .[jit,viz,sim,figures,fleet,identify]), not declared here
       so that rosdep installs the node without them; their rosdep keys, for a ROS install that wants
       them: jit python3-numba, sim python3-mujoco-pip, figures python3-matplotlib, identify
       python3-scipy (viz's rerun-sdk, the fleet's dask/distributed/fsspec/s3fs/gcsfs/pyarrow and
       identify's cvxpy/clarabel: pip only). -->

  <!-- The test extra's keys (the rest of it is pip only: requirements/test.lock). -->
  <test_depend>python3-colcon-common-extensions</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-cov</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
