# gui_node parameter defaults (types, ranges and descriptions: perception_nodes/params/gui_node.py)
gui_node:
  ros__parameters:
    use_objects: true        # wait for each of these result streams (per source stamp) ...
    use_lanes: true
    use_depth_seg: true
    use_scene: true
    sync_timeout_s: 1.5      # ... a safety net: a result known not to come (a later one arrived) is not waited
                             # for; longer when results lately came later; then draw with what is there, PARTIAL
    draw_untaken: false      # frames detection_node did not take have no results: not drawn (true: bare, PARTIAL)
    max_pending: 10          # frames held at most (each holds its decoded image)
    video_path: ""           # e.g. /tmp/hud.mp4 (mp4v); '' = off
    video_fps: 10.0
    live_port: 0             # e.g. 8080 -> http://127.0.0.1:8080/ ; 0 = off
    live_host: 127.0.0.1
    live_max_clients: 8
    jpeg_quality: 80
    safe_zone_m: 40.0        # no vehicle nearer than this -> "SAFE ZONE"
    ego_mask: auto           # the car's own hood / dashboard: outlined, nothing drawn on it; "" off | band:F | polygon:... | calibration:PATH | auto
    ego_mask_frames: 30      # ego_mask auto: estimated from this many frames
    autostart: true             # configure + activate at start; false: wait for lifecycle transitions
    diagnostics_budget_ms: 200.0   # /diagnostics: processing p50 over this WARN, over 2x ERROR; 0 = none
    diagnostics_stale_s: 3.0      # /diagnostics: STALE after this long without input
