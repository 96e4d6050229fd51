# Objects of one camera frame with distances.
std_msgs/Header header           # stamp and frame_id of the source camera image
ObjectDistance[] objects
bool depth_missing               # true when this frame was published without depth (timeout)
uint32 depth_timeouts_total      # frames published without depth since the node started
float32 processing_ms            # fusion time [ms]
