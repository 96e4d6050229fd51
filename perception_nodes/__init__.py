"""roadsense perception: ROS-free core libraries plus thin rclpy nodes (perception_nodes.nodes)."""

__version__ = "0.1.0"
