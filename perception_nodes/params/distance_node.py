"""distance_node's parameters (defaults: config/distance_node.yaml; the core's configuration from them:
fusion.engine.fusion_config)."""
from perception_nodes.params.schema import AUTOSTART_PARAMS, DIAGNOSTICS_PARAMS, EGO_MASK_PARAM, Param

LIVE = False
PARAMS = [
    Param("method", "distance method: 'hierarchical' (the paper's), 'median' (baseline), 'quantile' "
                    "(a low percentile of the box's depths) or 'contact' (the ground's depth at the box's "
                    "bottom edge, else the quantile; both beyond the paper)", read_only=True, type=str,
          choices=("hierarchical", "median", "quantile", "contact")),
    Param("quantile", "percentile of the 'quantile' method (also the 'contact' fallback)", 0.0, 100.0,
          read_only=True, type=float),
    Param("contact_band", "'contact': depth-map rows below the bottom edge fitted", 2, 100, read_only=True, type=int),
    Param("contact_min_visible", "'contact': share of the bottom edge that objects in front may leave visible "
                                 "at least", 0.0, 1.0, read_only=True, type=float),
    Param("contact_near_m", "'contact': objects nearer than this [m] keep the in-box quantile", 0.0, 200.0,
          read_only=True, type=float),
    Param("use_mask", "keep only depth pixels segmented as the object's classes (original code: off)", type=bool),
    Param("mask_classes", "Cityscapes train ids kept for vehicles when use_mask (car 13, truck 14, bus 15)",
          0, 255, type=list[int]),
    Param("mask_fallback", "when the mask leaves too few pixels (segmentation missed it), measure unmasked",
          type=bool),
    Param("exclude_occluders", "beyond the paper: blank overlapping boxes that stand in front (lower bottom edge)",
          type=bool),
    Param("min_valid_pixels", "fewer valid depth pixels in a box -> DISTANCE_NO_PIXELS", 1, 100000, type=int),
    Param("image_width", "source image width [px] until a CameraInfo arrives", 1, 100000, type=int),
    Param("image_height", "source image height [px] until a CameraInfo arrives", 1, 100000, type=int),
    Param("use_lanes", "pair with /perception/lanes (ego lane, lane departure); off: default corridor",
          read_only=True, type=bool),
    Param("sync_timeout_s", "safety net: after a frame's detections, wait this long for depth / lanes that are "
                            "neither in nor known to be skipped (longer when they have lately lagged more), "
                            "then publish it partial [s]", 0.0, 10.0, read_only=True, type=float),
    Param("max_pending", "frames waiting for their partners at most", 1, 1000, read_only=True, type=int),
    Param("iou_threshold", "tracker: minimum IoU to continue a track", 0.0, 1.0, read_only=True, type=float),
    Param("centre_threshold", "tracker: else max centre distance / box diagonal", 0.0, 10.0, read_only=True,
          type=float),
    Param("track_max_age_s", "tracker: drop a track unseen this long [s]", 0.0, 60.0, read_only=True, type=float),
    Param("alpha", "alpha-beta filter gain on distance", 0.0, 1.0, read_only=True, type=float),
    Param("beta", "alpha-beta filter gain on range rate", 0.0, 2.0, read_only=True, type=float),
    Param("min_closing_mps", "closing slower than this is 'not closing' (TTC = inf) [m/s]", 0.0, 10.0,
          read_only=True, type=float),
    Param("fcw_ttc_s", "forward-collision warning when the in-lane vehicle's TTC is below this [s]", 0.0, 60.0,
          read_only=True, type=float),
    Param("fcw_distance_m", "also warn when the in-lane vehicle is closer than this [m]; 0 = off", 0.0, 200.0,
          read_only=True, type=float),
    Param("lane_departure_offset", "lane-departure warning when |ego_offset| exceeds this", 0.0, 2.0,
          read_only=True, type=float),
    Param("pedestrian_warn_m", "pedestrian-ahead warning for in-corridor pedestrians closer than this [m]",
          0.0, 500.0, read_only=True, type=float),
    Param("light_min_score", "traffic lights under this detector score are ignored", 0.0, 1.0, read_only=True,
          type=float),
    Param("sign_min_score", "signs under this detector score are ignored", 0.0, 1.0, read_only=True, type=float),
    Param("ego_overlap", "share of a box's bottom edge inside the ego lane to count as in lane", 0.0, 1.0,
          read_only=True, type=float),
    EGO_MASK_PARAM,
    *AUTOSTART_PARAMS,
    *DIAGNOSTICS_PARAMS,
]
