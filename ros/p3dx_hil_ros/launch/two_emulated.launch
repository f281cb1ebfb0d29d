<!-- Two emulated P3-DX robots, each its own RosAria node under its own namespace, no hardware and no ARIA:
       ROS_PACKAGE_PATH=$PWD/ros:$ROS_PACKAGE_PATH roslaunch p3dx_hil_ros two_emulated.launch -->
<launch>
  <group ns="r1">
    <node pkg="p3dx_hil_ros" type="RosAria" name="RosAria" args="p3dxsim://r1" output="screen">
      <param name="odom_frame" value="r1/odom"/>
      <param name="base_link_frame" value="r1/base_link"/>
    </node>
  </group>
  <group ns="r2">
    <node pkg="p3dx_hil_ros" type="RosAria" name="RosAria" args="p3dxsim://r2" output="screen">
      <param name="odom_frame" value="r2/odom"/>
      <param name="base_link_frame" value="r2/base_link"/>
      <param name="cmd_vel_timeout" value="1.0"/>
    </node>
  </group>
</launch>
