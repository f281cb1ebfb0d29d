<?xml version="1.0"?>
<!-- A ROS package around `p3dx-hil ros`, only so that roslaunch (which starts nodes of packages) can start it:
     put this folder's parent on ROS_PACKAGE_PATH. Nothing here is built. -->
<package format="2">
  <name>p3dx_hil_ros</name>
  <version>0.1.0</version>
  <description>RosAria's interface on p3dx-hil's pure-Python P3-DX driver (p3dx-hil ros), for roslaunch</description>
  <maintainer email="p3dx-hil@localhost">p3dx-hil</maintainer>
  <license>MIT</license>
  <buildtool_depend>catkin</buildtool_depend>
</package>
