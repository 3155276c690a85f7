<?xml version="1.0"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.41.0</version>
  <description>tf2_msgs/msg/TFMessage alone (the definition of ros2/geometry2's tf2_msgs, so
    the same type and type hash), generated and compiled when mirror_pose_ros is installed:
    tf2_msgs has no ROS 2 Kilted wheel.</description>
  <maintainer email="mirror-pose-ros@users.noreply.invalid">mirror_pose_ros developers</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
