# sgdepth_node parameter defaults (types, ranges and descriptions: perception_nodes/params/sgdepth_node.py)
sgdepth_node:
  ros__parameters:
    weights: ""              # empty: the bundled perception_nodes/weights/sgdepth_synth.pt
    input_width: 0           # network input (multiples of 32); 0 = the size stored with the weights (bundled: see sgdepth_synth.md)
    input_height: 0
    scale_method: ground_plane  # ground_plane | fixed | relative; a real camera: KITTI AbsRel 0.28 vs 0.39 fixed, synthetic 0.055 vs 0.051 (docs/RESULTS.md)
    fixed_factor: 0.0        # 0: the factor calibrated with the weights
    camera_height_m: 1.5
    fx: 0.0                  # intrinsics in source pixels; 0 = derive (65 deg HFOV, centred principal point)
    fy: 0.0
    cx: 0.0
    cy: 0.0
    hfov_deg: 65.0
    mask_width: 480          # polygons traced on 480x270 masks (sub-pixel boundaries; val: sgdepth_synth.md); 0 = network width
    sidewalk_bias: 0.7       # subtracted from the sidewalk logit: ~ln 2, undoes the training's x2 sidewalk weight (val: sgdepth_synth.md)
    sidewalk_min_area: 0.001 # share of the image under which a sidewalk region is dropped (val: sgdepth_synth.md)
    sidewalk_min_solidity: 0.95  # contour instead of hull below this area / hull area; 0 = always the hull (val: sgdepth_synth.md)
    flip_average: false      # true: mean of the frame's and its mirror's outputs (the original's eval post-processing; 2x compute)
    follow_frames: false     # true: only the frames detection_node announces (config/graphs/full.yaml sets it)
    threads: 1
    backend: auto             # torch | onnxruntime | openvino | auto: the fastest installed, measured once (inference/)
    device: cpu               # cpu | cuda | auto
    autostart: true             # configure + activate at start; false: wait for lifecycle transitions
    diagnostics_budget_ms: 400.0   # /diagnostics: processing p50 over this WARN, over 2x ERROR; 0 = none
    diagnostics_stale_s: 3.0      # /diagnostics: STALE after this long without input
