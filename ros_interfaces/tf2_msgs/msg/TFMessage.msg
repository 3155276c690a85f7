# A set of transforms (ros2/geometry2 tf2_msgs/msg/TFMessage, BSD-3-Clause: NOTICE).
geometry_msgs/TransformStamped[] transforms
