# distance_node parameter defaults (descriptions and ranges: perception_nodes/nodes/distance_node.py)
distance_node:
  ros__parameters:
    method: hierarchical        # the paper's method; "median" = the median-of-box baseline; "quantile" (below)
    quantile: 10.0              # percentile of the "quantile" method
    use_mask: false             # the original code left the segmentation mask off (see `perception eval distance`)
    mask_classes: [13, 14, 15]  # car, truck, bus (Cityscapes train ids); pedestrians use person / rider
    mask_fallback: true         # mask leaves < min_valid_pixels (segmentation missed the object): measure unmasked
    exclude_occluders: false    # beyond the paper: blank overlapping boxes in front (see `perception eval distance`)
    min_valid_pixels: 1         # fewer valid depth pixels in a box -> DISTANCE_NO_PIXELS
    image_width: 1280           # source image size until /camera/camera_info says otherwise
    image_height: 720
    use_lanes: true             # pair with /perception/lanes; false: default corridor, no lane departure
    sync_timeout_s: 0.3         # then the frame goes out partial (no depth -> DISTANCE_NO_DEPTH)
    max_pending: 30
    # tracker
    iou_threshold: 0.3
    centre_threshold: 0.5       # centre distance / mean box diagonal, for objects that moved too far for IoU
    track_max_age_s: 1.0
    alpha: 0.35                 # alpha-beta gains: near critical damping, std of the smoothed distance ~0.5x raw
    beta: 0.07
    min_closing_mps: 0.3        # slower closing -> TTC +inf
    # scene / warnings
    fcw_ttc_s: 2.5              # forward-collision warning: in-lane vehicle with TTC below this
    fcw_distance_m: 0.0         # ... or closer than this (0 = off)
    lane_departure_offset: 0.8  # |ego_offset| above this (0 centred, 1 on the line)
    pedestrian_warn_m: 25.0
    light_min_score: 0.3
    sign_min_score: 0.3
    ego_overlap: 0.3            # share of the box's bottom edge inside the ego lane
