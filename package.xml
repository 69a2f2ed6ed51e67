<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hill_rig_ros</name>
  <!-- The one place the version is written: setup.py reads it from here. -->
  <version>0.1.0</version>
  <description>
    Virtual muscle-tendon rig: a Hill-type muscle-tendon complex (Guenther, Schmitt and
    Wank 2007) pulling a hanging mass, driven and read out over ROS 2 like the real
    piglet rig (stimulation, electromagnet trigger, 1 kHz strain gauge and encoder),
    with a model lab that finds what a model gets wrong.
  </description>
  <maintainer email="hill-rig@example.org">hill_rig_ros maintainers</maintainer>
  <license file="LICENSE">Apache-2.0</license>

  <!-- The project's addresses. example.org, like the maintainer address above, stands for
       the host the package is published on: set the real ones there before a release. -->
  <url type="website">https://example.org/hill_rig_ros</url>
  <url type="repository">https://example.org/hill_rig_ros.git</url>
  <url type="bugtracker">https://example.org/hill_rig_ros/issues</url>

  <!-- ROS interfaces used by the nodes (hill_rig_ros/nodes). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>

  <!-- Python libraries: the rosdep keys of setup.py's install_requires. -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- rosdep resolves python3-numba on Debian; on Ubuntu noble it has no definition:
       there skip that key in rosdep install (option skip-keys) and pip install numba. -->
  <exec_depend>python3-numba</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
