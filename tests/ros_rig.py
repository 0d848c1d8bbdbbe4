"""Publishers a test rig needs to feed a node LiDAR and poses over DDS, with the QoS the nodes subscribe with."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from tf2_msgs.msg import TFMessage


def reliable_qos(depth: int) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


def lidar_and_tf_publishers(node, *, depth: int) -> tuple:
    """(``/lidar_top``, ``/tf``, latched ``/tf_static``) publishers on ``node``."""
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return (node.create_publisher(PointCloud2, "/lidar_top", reliable_qos(depth)),
            node.create_publisher(TFMessage, "/tf", reliable_qos(depth)),
            node.create_publisher(TFMessage, "/tf_static", latched))
