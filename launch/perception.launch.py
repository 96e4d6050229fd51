"""`ros2 launch perception_nodes perception.launch.py [bag:=PATH]`: the whole graph of config/graphs/full.yaml
on a full ROS 2 install (the same nodes, parameters and remappings as `perception launch full.yaml`; built by
perception_nodes.core.ros_launch). Without a bag, start your own camera on /camera/image_raw instead and set
the bag_player aside, or use `perception run` / `perception live`."""
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from perception_nodes.core.ros_launch import PACKAGE, launch_nodes

GRAPH = "full.yaml"


def generate_launch_description() -> LaunchDescription:
    graph = Path(get_package_share_directory(PACKAGE)) / "config" / "graphs" / GRAPH
    bag = DeclareLaunchArgument("bag", default_value="", description="rosbag2 folder bag_player replays")
    overrides = {"bag_player": {"bag": LaunchConfiguration("bag")}}
    return LaunchDescription([bag, *(Node(**kwargs) for kwargs in launch_nodes(graph, overrides))])
