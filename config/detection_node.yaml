# Defaults of detection_node (types, ranges and descriptions: perception_nodes/params/detection_node.py).
detection_node:
  ros__parameters:
    mode: single              # single: one model (class_set) | two_models: objects + signs (as the paper)
    weights: ""               # single mode; "" = bundled perception_nodes/weights/yolov5_synth.pt
    class_set: all            # single mode: all | objects | signs
    objects_weights: ""       # two_models mode: model with classes "objects"
    signs_weights: ""         # two_models mode: model with classes "signs"
    conf_objects: 0.6         # score threshold of vehicles (best F1 on val seeds 1 000 000..119; yolov5_synth.md)
    conf_lights: 0.45         # detector score threshold of traffic lights while no light refiner runs (best F1 on val seeds; yolov5_synth.md)
    conf_pedestrians: 0.5     # detector score threshold of pedestrians while no pedestrian refiner runs (yolov5_synth.md)
    iou_objects: 0.45         # NMS IoU of the objects (or the single) model
    conf_signs: 0.6           # detector score threshold of the signs while no sign refiner runs (yolov5_synth.md)
    iou_signs: 0.45           # NMS IoU of the signs model (two_models mode)
    input_width: 0            # letterbox target [px]; 0 = the size stored in the weights (bundled: 1280x736)
    input_height: 0           # padded to a multiple of 32
    max_det: 300
    coarse_scale: 0.4         # second pass at this fraction of the input for near, large objects; 0 = off (val: yolov5_synth.md)
    coarse_min_height: 120.0  # coarse-pass boxes shorter than this [px] are dropped
    zoom_factor: 2.0          # magnified pass over zoom_band for far, small objects; <= 1 = off (val: yolov5_synth.md)
    zoom_band: [0.25, 0.32, 0.75, 0.68]   # x0, y0, x1, y1 as image fractions (around the horizon)
    zoom_max_height: 48.0     # zoom-pass boxes this tall or taller [px] are dropped
    zoom_classes: [vehicle, pedestrian]
    far_zoom_factor: 3.0      # a second, stronger zoom over a thin strip at the horizon for the farthest pedestrians; <= 1 = off (val: yolov5_synth.md)
    far_zoom_band: [0.35, 0.41, 0.72, 0.51]  # x0, y0, x1, y1 as image fractions
    far_zoom_max_height: 30.0 # far-zoom boxes this tall or taller [px] are dropped
    far_zoom_classes: [pedestrian]
    threads: 2                # torch CPU threads
    backend: auto             # torch | onnxruntime | openvino | auto: the fastest installed, measured once (inference/)
    device: cpu               # cpu | cuda | auto
    light_classifier: true    # colour of traffic lights by the RegNetY classifier
    light_weights: ""         # "" = bundled perception_nodes/weights/regnety_lights.pt
    sign_classifier: true     # second stage: sign type from the full-resolution crop
    sign_weights: ""          # "" = bundled perception_nodes/weights/yolov5_synth_signs_cls.pt
    pedestrian_refiner: true  # second stage: re-score and re-fit pedestrian candidates on enlarged crops (refiner_pedestrian.md)
    pedestrian_refiner_weights: ""   # "" = bundled perception_nodes/weights/refiner_pedestrian.pt
    pedestrian_candidate_conf: 0.05  # detector score a pedestrian candidate needs to reach the refiner
    pedestrian_refiner_conf: 0.55    # threshold of the refiner's score (middle of the val plateau 0.5-0.6; yolov5_synth.md)
    sign_refiner: true        # the same for traffic signs (refiner_sign.md)
    sign_refiner_weights: ""  # "" = bundled perception_nodes/weights/refiner_sign.pt
    sign_candidate_conf: 0.2  # detector score a sign candidate needs to reach the refiner
    sign_refiner_conf: 0.65   # threshold of the refiner's score (refiner_sign.md)
    traffic_light_refiner: true       # the same for traffic lights (refiner_traffic_light.md)
    traffic_light_refiner_weights: "" # "" = bundled perception_nodes/weights/refiner_traffic_light.pt
    traffic_light_candidate_conf: 0.1 # detector score a light candidate needs to reach the refiner
    traffic_light_refiner_conf: 0.6   # threshold of the refiner's score (refiner_traffic_light.md)
    hysteresis_frames: 3      # frames a light's new colour must persist before it is reported (a new light: its first reading); 1 = off
    ego_mask: auto            # the car's own hood / dashboard, whose boxes are dropped: "" off | band:F | polygon:x1,y1,... (image fractions) | calibration:PATH | auto
    ego_mask_frames: 30       # ego_mask auto: estimated from this many frames (logged as a polygon to paste above)
    autostart: true             # configure + activate at start; false: wait for lifecycle transitions
    diagnostics_budget_ms: 1500.0   # /diagnostics: processing p50 over this WARN, over 2x ERROR; 0 = none
    diagnostics_stale_s: 3.0      # /diagnostics: STALE after this long without input
