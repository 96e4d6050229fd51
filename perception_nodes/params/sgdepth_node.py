"""sgdepth_node's parameters (defaults: config/sgdepth_node.yaml; the core's configuration from them:
depth.pipeline.pipeline_config)."""
from perception_nodes.params.schema import (
    BACKEND_PARAMS,
    AUTOSTART_PARAMS,
    DIAGNOSTICS_PARAMS,
    FOLLOW_FRAMES_PARAM,
    THREADS_PARAM,
    Param,
)

LIVE = False
PARAMS = [
    Param("weights", "SGDepth weights file; empty = the bundled perception_nodes/weights/sgdepth_synth.pt",
          read_only=True, type=str),
    Param("input_width", "network input width [px], multiple of 32; 0 = the size the weights were trained at "
                         "(stored in our bundles; 640 for the published model.pth)", 0, 2048, read_only=True,
          type=int),
    Param("input_height", "network input height [px], multiple of 32; 0 = the weights' (192 for model.pth)",
          0, 2048, read_only=True, type=int),
    Param("scale_method", "metric scale: 'ground_plane' (per frame, road pixels + camera height), "
                          "'fixed' (one constant factor) or 'relative'", read_only=True, type=str,
          choices=("ground_plane", "fixed", "relative")),
    Param("fixed_factor", "constant depth factor for 'fixed' (and the ground-plane fallback); "
                          "0 = the one calibrated with the weights", 0.0, 1000.0, read_only=True, type=float),
    Param("camera_height_m", "camera height above the road [m]", 0.1, 10.0, read_only=True, type=float),
    Param("fx", "focal length x in source pixels; 0 = from hfov_deg", 0.0, 1e5, read_only=True, type=float),
    Param("fy", "focal length y in source pixels; 0 = fx", 0.0, 1e5, read_only=True, type=float),
    Param("cx", "principal point x in source pixels; 0 = image centre", 0.0, 1e5, read_only=True, type=float),
    Param("cy", "principal point y in source pixels; 0 = image centre", 0.0, 1e5, read_only=True, type=float),
    Param("hfov_deg", "horizontal field of view used when fx = 0 [deg]", 10.0, 170.0, read_only=True, type=float),
    Param("mask_width", "width [px] of the road / sidewalk masks the polygons are traced on (source aspect; "
                        "the network's margins upsampled bilinearly); 0 = the network width", 0, 4096, read_only=True,
          type=int),
    Param("sidewalk_bias", "subtracted from the sidewalk logit before the masks (the training weighted "
                           "sidewalk x2, which biases it by about log 2)", -10.0, 10.0, read_only=True, type=float),
    Param("sidewalk_min_area", "sidewalk regions (after closing) smaller than this share of the image are "
                               "dropped before the hulls", 0.0, 0.1, read_only=True, type=float),
    Param("sidewalk_min_solidity", "a sidewalk region filling less of its convex hull than this keeps its "
                                   "contour (a curved strip); 0 = always the hull, as the paper", 0.0, 1.0,
          read_only=True, type=float),
    Param("flip_average", "average the network's outputs for the frame and its mirror image (twice the "
                          "compute)", read_only=True, type=bool),
    FOLLOW_FRAMES_PARAM,
    THREADS_PARAM,
    *BACKEND_PARAMS,
    *AUTOSTART_PARAMS,
    *DIAGNOSTICS_PARAMS,
]
