"""lane_node's parameters (defaults: config/lane_node.yaml; the core's configuration from them:
lanes.pipeline.lane_config). The post-processing ones (not read_only) apply when set at run time."""
from perception_nodes.params.schema import (
    BACKEND_PARAMS,
    AUTOSTART_PARAMS,
    DIAGNOSTICS_PARAMS,
    EGO_MASK_FRAMES_PARAM,
    EGO_MASK_PARAM,
    FOLLOW_FRAMES_PARAM,
    THREADS_PARAM,
    Param,
)

LIVE = True
PARAMS = [
    Param("weights", "PINet weights (ours or a published CULane .pkl); empty = the bundled "
                     "perception_nodes/weights/pinet_synth.pt", read_only=True, type=str),
    Param("n_blocks", "hourglass blocks to run (cuts the network); 0 = all in the checkpoint", 0, 8, read_only=True,
          type=int),
    Param("threshold_point", "key-point threshold on the raw confidence; 0 = the value stored with the "
                             "weights (the published checkpoints: the original 0.96)", 0.0, 2.0, type=float),
    Param("threshold_instance", "instance clustering distance threshold (original: 0.08)", 0.0, 10.0, type=float),
    Param("min_points", "a lane needs at least this many key points; 0 = the value stored with the weights "
                        "(the published checkpoints: the original 6, i.e. more than 5)", 0, 100, type=int),
    Param("lone_line_min_confidence", "a line found alone needs this mean key-point confidence (else no lane "
                                      "is reported); 0 = the value stored with the weights, at or below "
                                      "threshold_point = off", 0.0, 2.0, type=float),
    Param("polyline_step_px", "row spacing of the output polylines [px]", 1.0, 100.0, type=float),
    Param("polyline_degree", "degree of the smooth x(y) fit per lane", 1, 3, type=int),
    Param("dynamic_roi", "pair frames with /perception/depth_seg and clip lanes to the road ROI", read_only=True,
          type=bool),
    Param("roi_timeout_s", "wait this long for the frame's segmentation, then use the static ROI [s]",
          0.0, 10.0, read_only=True, type=float),
    Param("roi_dilate_px", "dilation of the filled road hull [px]", 0, 200, type=int),
    Param("roi_erode_px", "erosion after the dilation [px]", 0, 200, type=int),
    Param("static_roi_top_y", "static trapezoid: top edge as a fraction of the image height", 0.0, 1.0, type=float),
    Param("static_roi_top_left", "static trapezoid: top-left x as a fraction of the width", 0.0, 1.0, type=float),
    Param("static_roi_top_right", "static trapezoid: top-right x as a fraction of the width", 0.0, 1.0, type=float),
    Param("static_roi_bottom_left", "static trapezoid: bottom-left x as a fraction of the width", 0.0, 1.0,
          type=float),
    Param("static_roi_bottom_right", "static trapezoid: bottom-right x as a fraction of the width", 0.0, 1.0,
          type=float),
    Param("lane_width_m", "lane width prior, used where one ego-lane edge is unmarked [m]", 1.0, 10.0, type=float),
    Param("camera_height_m", "camera height above the road, for that prior [m]", 0.1, 10.0, type=float),
    Param("max_pending", "frames waiting for their segmentation at most", 1, 1000, read_only=True, type=int),
    FOLLOW_FRAMES_PARAM,
    THREADS_PARAM,
    *BACKEND_PARAMS,
    EGO_MASK_PARAM,
    EGO_MASK_FRAMES_PARAM,
    *AUTOSTART_PARAMS,
    *DIAGNOSTICS_PARAMS,
]
