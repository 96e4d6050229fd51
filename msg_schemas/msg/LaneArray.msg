# Lanes of one camera frame, with the region they were clipped to.

uint8 ROI_DYNAMIC=0   # ROI built from the road mask of the same frame
uint8 ROI_STATIC=1    # fallback trapezoid: no segmentation for the frame arrived in time

std_msgs/Header header                     # stamp and frame_id of the source camera image
Lane[] lanes
geometry_msgs/Point32[] roi_polygon        # ROI outline [px]; z unused
uint8 roi_source                           # ROI_* above
geometry_msgs/Point32[] ego_lane_polygon   # area between the ego lane's lines inside the ROI [px]; empty if unknown
float32 ego_lane_area_px                   # area of ego_lane_polygon [px^2]; 0 if unknown
float32 ego_offset                         # ego position in its lane: 0 centred, -1 / +1 on the left / right line; NaN if unknown
float32 processing_ms                      # pre-processing + network + post-processing time [ms]
