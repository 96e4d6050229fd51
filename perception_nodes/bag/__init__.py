"""rosbag2 read (rosbags) / write (mcap, sqlite3; crash-safe, split) and recovery; no rclpy."""
from perception_nodes.bag.reader import (BagError, BagMessage, BagNeedsRecoveryError, BagNotFoundError, BagReader,
                                         NoImageTopicError, TopicInfo, describe_topics, read_messages)
from perception_nodes.bag.types import IMAGE_TYPES, ros_class, to_ros, typestore
from perception_nodes.bag.writer import BagWriter, reliable_qos

__all__ = ["BagError", "BagMessage", "BagNeedsRecoveryError", "BagNotFoundError", "BagReader", "BagWriter",
           "IMAGE_TYPES", "NoImageTopicError", "TopicInfo", "describe_topics", "read_messages", "reliable_qos",
           "ros_class", "to_ros", "typestore"]
