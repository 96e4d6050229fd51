"""A whole camera -> perception chain moves into a namespace: every topic of a node is relative, so
a second camera stack (/car1, /car2, ...) runs beside the first without remaps."""
from __future__ import annotations

from pathlib import Path

import torch
from perception_msgs.msg import LaneArray

from harness import node


def test_camera_and_lane_node_run_in_a_namespace(probe, ros_graph, tmp_path: Path) -> None:
    from perception_nodes.models.pinet import PINet

    torch.manual_seed(0)
    weights = tmp_path / "tiny_pinet.pt"
    torch.save({"state_dict": PINet(n_blocks=1, width=16).state_dict(),
                "config": {"n_blocks": 1, "width": 16, "input_hw": [128, 256]}}, weights)
    namespaced = probe.subscribe("/car1/perception/lanes", LaneArray)
    root = probe.subscribe("/perception/lanes", LaneArray)
    ros_graph({"nodes": [
        node("camera_node", "camera", namespace="/car1", restart="never",
             parameters={"source": "test_pattern", "rate": 10.0, "width": 320, "height": 180}),
        node("lane_node", "lane", namespace="/car1", restart="never",
             parameters={"weights": str(weights), "threads": 1, "roi_timeout_s": 0.2}),
    ]})
    lanes = namespaced.wait_for(3, timeout=60)
    assert all(msg.roi_source == LaneArray.ROI_STATIC for msg in lanes)  # no sgdepth_node in /car1
    assert root.count == 0, "lanes leaked onto the root namespace"
