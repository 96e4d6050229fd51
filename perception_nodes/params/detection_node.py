"""detection_node's parameters (defaults: config/detection_node.yaml; the core from them:
detection.detector.pipeline_from_params). The thresholds (not read_only) apply when set at run time."""
from perception_nodes import classes
from perception_nodes.params.schema import (
    BACKEND_PARAMS,
    AUTOSTART_PARAMS,
    DIAGNOSTICS_PARAMS,
    EGO_MASK_FRAMES_PARAM,
    EGO_MASK_PARAM,
    THREADS_PARAM,
    Param,
)

LIVE = True


def _refiner_params(category: str) -> list[Param]:
    name = category.replace("_", "-")
    return [Param(f"{category}_refiner", f"re-score and re-fit {name} candidates on enlarged full-resolution "
                  "crops (second stage); off or not loaded: the detector's own boxes and threshold", read_only=True,
                  type=bool),
            Param(f"{category}_refiner_weights", f"weights of the {name} refiner; '' = bundled", read_only=True,
                  type=str),
            Param(f"{category}_candidate_conf", f"detector score a {name} candidate needs to reach the refiner",
                  0.0, 1.0, type=float),
            Param(f"{category}_refiner_conf", f"threshold of the {name} refiner's score", 0.0, 1.0, type=float)]


PARAMS = [
    Param("mode", "'single': one model of class_set; 'two_models': objects_weights + signs_weights",
          read_only=True, type=str, choices=("single", "two_models")),
    Param("weights", "single mode: YOLOv5 weights (bundle, state dict or official .pt); '' = bundled",
          read_only=True, type=str),
    Param("class_set", "single mode: class set of the model: all | objects | signs", read_only=True, type=str,
          choices=tuple(classes.CLASS_SETS)),
    Param("objects_weights", "two_models mode: weights of the objects model (vehicle, pedestrian, "
          "traffic_light)", read_only=True, type=str),
    Param("signs_weights", "two_models mode: weights of the 15-class traffic-sign model", read_only=True, type=str),
    Param("conf_objects", "score (obj x cls) threshold of vehicles", 0.0, 1.0, type=float),
    Param("conf_lights", "detector score threshold of traffic lights (while no traffic-light refiner runs)",
          0.0, 1.0, type=float),
    Param("conf_pedestrians", "detector score threshold of pedestrians (while no pedestrian refiner runs)",
          0.0, 1.0, type=float),
    Param("iou_objects", "NMS IoU threshold of the objects model (or of the single model)", 0.0, 1.0, type=float),
    Param("conf_signs", "detector score threshold of the traffic-sign classes (while no sign refiner runs)",
          0.0, 1.0, type=float),
    Param("iou_signs", "NMS IoU threshold of the signs model (two_models mode)", 0.0, 1.0, type=float),
    Param("input_width", "network input width [px] (letterbox target); 0 = the size stored in the weights",
          0, 4096, read_only=True, type=int),
    Param("input_height", "network input height [px], padded to a multiple of 32; 0 = from the weights",
          0, 4096, read_only=True, type=int),
    Param("max_det", "most detections per model and frame", 1, 10000, read_only=True, type=int),
    Param("coarse_scale", "second, coarse pass at this fraction of the input size for near objects "
          "larger than the network saw whole in training; 0 = off", 0.0, 0.95, read_only=True, type=float),
    Param("coarse_min_height", "coarse-pass boxes shorter than this [px, original image] are dropped "
          "(the full-resolution pass is better for them)", 0.0, 4096.0, read_only=True, type=float),
    Param("zoom_factor", "magnified pass over zoom_band for far, small objects (2 = twice the size); "
          "<= 1 = off", 0.0, 4.0, read_only=True, type=float),
    Param("zoom_band", "the band the zoom pass magnifies: [x0, y0, x1, y1] as fractions of the image "
          "(around the horizon)", 0.0, 1.0, read_only=True, type=list[float], size=4),
    Param("zoom_max_height", "zoom-pass boxes at least this tall [px, original image] are dropped",
          1.0, 4096.0, read_only=True, type=float),
    Param("zoom_classes", "classes the zoom pass reports (the others come from the full-resolution pass)",
          read_only=True, type=list[str]),
    Param("far_zoom_factor", "a second, stronger zoom over far_zoom_band, a thin strip at the horizon, for the "
          "farthest pedestrians; <= 1 = off", 0.0, 6.0, read_only=True, type=float),
    Param("far_zoom_band", "the strip the far zoom magnifies: [x0, y0, x1, y1] as fractions of the image",
          0.0, 1.0, read_only=True, type=list[float], size=4),
    Param("far_zoom_max_height", "far-zoom boxes at least this tall [px, original image] are dropped",
          1.0, 4096.0, read_only=True, type=float),
    Param("far_zoom_classes", "classes the far zoom reports", read_only=True, type=list[str]),
    THREADS_PARAM,
    *BACKEND_PARAMS,
    Param("light_classifier", "classify the colour of traffic lights (RegNetY); off: LIGHT_UNKNOWN",
          read_only=True, type=bool),
    Param("light_weights", "weights of the light classifier; '' = bundled", read_only=True, type=str),
    Param("sign_classifier", "re-read each sign's type from the full-resolution crop (second stage)",
          read_only=True, type=bool),
    Param("sign_weights", "weights of the sign-type classifier; '' = bundled", read_only=True, type=str),
    *(param for category in classes.REFINER_CATEGORIES for param in _refiner_params(category)),
    Param("hysteresis_frames", "frames a light's new colour must persist before it is reported (a new light "
          "reports its first reading); 1 = off", 1, 100, read_only=True, type=int),
    EGO_MASK_PARAM,
    EGO_MASK_FRAMES_PARAM,
    *AUTOSTART_PARAMS,
    *DIAGNOSTICS_PARAMS,
]
