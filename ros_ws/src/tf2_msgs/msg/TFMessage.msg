# The message every vehicle stack publishes on /tf and /tf_static (same definition as ROS 2's tf2_msgs).
geometry_msgs/TransformStamped[] transforms
