"""rosbag2 read / write (sqlite3 and mcap) on rosbags; no rclpy."""
from perception_nodes.bag.reader import (BagError, BagMessage, BagNotFoundError, BagReader, NoImageTopicError,
                                         TopicInfo, describe_topics, read_messages)
from perception_nodes.bag.types import IMAGE_TYPES, ros_class, to_ros, typestore
from perception_nodes.bag.writer import BagWriter, reliable_qos

__all__ = ["BagError", "BagMessage", "BagNotFoundError", "BagReader", "BagWriter", "IMAGE_TYPES",
           "NoImageTopicError", "TopicInfo", "describe_topics", "read_messages", "reliable_qos", "ros_class",
           "to_ros", "typestore"]
