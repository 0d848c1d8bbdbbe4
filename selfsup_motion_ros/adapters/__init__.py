"""ROS message <-> numpy / core types, duck-typed over rclpy messages and rosbags' deserialised messages.

Modules: ``msg_types`` (message classes of either flavour, stamps), ``pointcloud2``, ``image``, ``camera_info``,
``transforms``. Nothing here imports rclpy; ``msg_types.rclpy_message_types()`` imports the message packages when called.
"""
