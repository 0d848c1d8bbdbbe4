"""Self-supervised BEV motion prediction from LiDAR and cameras, as ROS 2 nodes and offline tools.

The package is split into a ROS-free core (``core``, ``sim``, ``data``, ``labels``, ``model``, ``training``),
thin message adapters (``adapters``) that work on rclpy and rosbags messages alike, and thin rclpy nodes (``nodes``).
"""

__version__ = "0.1.0"
