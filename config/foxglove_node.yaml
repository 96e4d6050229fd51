# foxglove_node parameter defaults (types, ranges and descriptions: perception_nodes/params/foxglove_node.py)
foxglove_node:
  ros__parameters:
    host: 127.0.0.1          # the Foxglove app connects to ws://127.0.0.1:8765; another address: no authentication
    port: 8765               # Foxglove's default; 0 = any free port (logged)
    channels: [camera, depth, hud, detections, objects, lanes, scene]  # each ROS topic subscribed only while watched
    jpeg_quality: 75         # camera and HUD images, JPEG for bandwidth
    mcap_path: ""            # e.g. /tmp/foxglove.mcap: the served channels into a file too (all subscribed); '' = off
    message_backlog: 32      # per client; a slow client loses the oldest messages instead of falling behind
    diagnostics_budget_ms: 50.0   # /diagnostics: conversion p50 over this WARN, over 2x ERROR; 0 = none
    diagnostics_stale_s: 3.0      # /diagnostics: STALE after this long without input (while watched)
