"""MCAP (ROS 2 bag) helpers that need no rclpy: schema text, writer and readers.

Only ``mcap``, ``mcap-ros2-support`` and the ament index of message definitions are used, so
these work in offline tools and tests as well as inside nodes.
"""

from rfgun_ros.bag.reader import bag_info, read_messages, read_raw, read_raw_tolerant
from rfgun_ros.bag.schemas import message_definition
from rfgun_ros.bag.writer import BagWriteError, BagWriter, qos_profiles_yaml

__all__ = ['BagWriteError', 'BagWriter', 'bag_info', 'message_definition', 'read_messages', 'read_raw',
           'read_raw_tolerant', 'qos_profiles_yaml']
