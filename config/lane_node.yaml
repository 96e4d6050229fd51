# lane_node parameter defaults (types, ranges and descriptions: perception_nodes/params/lane_node.py)
lane_node:
  ros__parameters:
    weights: ""                 # empty: the bundled perception_nodes/weights/pinet_synth.pt
    n_blocks: 0                 # 0: every hourglass block in the checkpoint
    threshold_point: 0.0        # 0: the weights' own (published checkpoints: the original 0.96)
    threshold_instance: 0.08
    min_points: 0               # 0: the weights' own (published checkpoints: the original 6, "more than 5")
    lone_line_min_confidence: 0.0  # 0: the weights' own (published checkpoints: off); a weak lone line is dropped
    polyline_step_px: 10.0
    polyline_degree: 2
    dynamic_roi: true           # pair with /perception/depth_seg of the same stamp
    roi_timeout_s: 0.5          # then the static trapezoid
    roi_dilate_px: 15
    roi_erode_px: 5
    static_roi_top_y: 0.55
    static_roi_top_left: 0.40
    static_roi_top_right: 0.60
    static_roi_bottom_left: 0.0
    static_roi_bottom_right: 1.0
    lane_width_m: 3.3           # ego lane with one unmarked edge: width prior on a flat road
    camera_height_m: 1.5
    max_pending: 30
    follow_frames: false        # true: only the frames detection_node announces (config/graphs/full.yaml sets it)
    threads: 1
    backend: auto             # torch | onnxruntime | openvino | auto: the fastest installed, measured once (inference/)
    device: cpu               # cpu | cuda | auto
    ego_mask: auto               # the car's own hood / dashboard, cut out of the ROI: "" off | band:F | polygon:x1,y1,... | calibration:PATH | auto
    ego_mask_frames: 30         # ego_mask auto: estimated from this many frames
    autostart: true             # configure + activate at start; false: wait for lifecycle transitions
    diagnostics_budget_ms: 200.0   # /diagnostics: processing p50 over this WARN, over 2x ERROR; 0 = none
    diagnostics_stale_s: 3.0      # /diagnostics: STALE after this long without input
