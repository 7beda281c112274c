# The message of /tf and /tf_static, as in ROS 2's geometry2/tf2_msgs (same name, same field, same type
# hash): every transform of one instant.
geometry_msgs/TransformStamped[] transforms
