# distance_node parameter defaults (types, ranges and descriptions: perception_nodes/params/distance_node.py)
distance_node:
  ros__parameters:
    # `perception eval distance --frames 300` with the bundled SGDepth (test seeds 2000000..2000299, 312 vehicles
    # >= 6000 px^2), mean RA / share RA>0.8: contact, mask off, occluders excluded (this default) 0.938 / 0.962;
    # quantile, same 0.932 / 0.949; the paper's hierarchical method 0.832 / 0.731 (mask off, as the original),
    # 0.867 / 0.846 (on). The method and its parameters were chosen on val seeds 1000000.. (README, Distance).
    method: contact             # "hierarchical" = the paper's method; "median" = the baseline; "quantile"; "contact"
    quantile: 10.0              # percentile of the "quantile" method (and of the "contact" fallback)
    contact_band: 6             # "contact": depth-map rows below the box's bottom edge fitted
    contact_min_visible: 0.3    # "contact": at least this share of the bottom edge not hidden by objects in front
    contact_near_m: 8.0         # "contact": nearer objects (by the in-box quantile) keep the quantile
    use_mask: false             # the original code left the segmentation mask off (on: 0.883 / 0.814 above)
    mask_classes: [13, 14, 15]  # car, truck, bus (Cityscapes train ids); pedestrians use person / rider
    mask_fallback: true         # mask leaves < min_valid_pixels (segmentation missed the object): measure unmasked
    exclude_occluders: true     # beyond the paper: blank overlapping boxes in front (off: 0.876 / 0.798 above)
    min_valid_pixels: 1         # fewer valid depth pixels in a box -> DISTANCE_NO_PIXELS
    image_width: 1280           # source image size until /camera/camera_info says otherwise
    image_height: 720
    use_lanes: true             # pair with /perception/lanes; false: default corridor, no lane departure
    sync_timeout_s: 0.3         # safety net after the detections (a skipped depth / lanes is known at once; longer
                                # when they lately came later): then partial (no depth -> DISTANCE_NO_DEPTH)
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
    ego_mask: auto              # the car's own hood / dashboard: its detections get no distance; "" off | band:F | polygon:... | calibration:PATH | auto (= detection_node's)
    autostart: true             # configure + activate at start; false: wait for lifecycle transitions
    diagnostics_budget_ms: 100.0   # /diagnostics: processing p50 over this WARN, over 2x ERROR; 0 = none
    diagnostics_stale_s: 3.0      # /diagnostics: STALE after this long without input
