# All detections of one camera frame.
std_msgs/Header header    # stamp and frame_id of the source camera image
Detection[] detections
string model              # which weights produced these (file name)
float32 processing_ms     # pre-processing + network + post-processing time [ms]
