# Depth and semantic segmentation of ONE camera frame, so consumers never pair them.

# scale_method: how relative depth was turned into metres
uint8 SCALE_RELATIVE=0       # no metric scale: depth is only correct up to a factor
uint8 SCALE_FIXED_FACTOR=1   # a constant factor (scale_factor) as the original
uint8 SCALE_GROUND_PLANE=2   # per-frame factor fitted to road pixels from camera height and intrinsics
uint8 SCALE_METRIC_NETWORK=3 # the network was trained to output metres directly

std_msgs/Header header        # stamp and frame_id of the source camera image
sensor_msgs/Image depth       # 32FC1, z-depth [m]; NaN where unknown. Its size may be smaller than the camera image
sensor_msgs/Image class_ids   # mono8, Cityscapes train ids (road 0, sidewalk 1, ..., bus 15), 255 = unlabelled; same size as depth
uint8 scale_method            # SCALE_* above
float32 scale_factor          # multiplier applied to the network's relative depth (1 when not applicable)
geometry_msgs/Polygon road_polygon          # road outline in source-image pixels (convex hull of the cleaned road mask)
geometry_msgs/Polygon[] sidewalk_polygons   # sidewalk outlines in source-image pixels, largest first
float32 processing_ms         # pre-processing + network + post-processing time [ms]
