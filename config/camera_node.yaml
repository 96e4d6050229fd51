# Defaults of camera_node (types, ranges and descriptions: perception_nodes/params/camera_node.py).
camera_node:
  ros__parameters:
    source: synthetic         # video file | image folder | /dev/videoN | synthetic | test_pattern
    seed: 0
    rate: 30.0                # Hz; 0 = the source's own frame rate
    loop: true                # video file / image folder start again at the end
    width: 0                  # output size [px]; 0 = native
    height: 0
    frame_id: camera
    calibration_file: ""      # ROS camera_info YAML; overrides fx/fy/cx/cy
    fx: 0.0                   # 0 = from hfov_deg
    fy: 0.0
    cx: 0.0
    cy: 0.0
    hfov_deg: 65.0
    wait_for_subscribers: 0   # >0: hold the first frame until that many image subscribers
    qos_depth: 10             # publisher history; 0 = keep all (never lose a frame, may slow down)
    autostart: true             # configure + activate at start; false: wait for lifecycle transitions
    diagnostics_budget_ms: 0.0   # /diagnostics: processing p50 over this WARN, over 2x ERROR; 0 = none
    diagnostics_stale_s: 3.0      # /diagnostics: STALE after this long without input
