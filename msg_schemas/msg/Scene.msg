# What the driver needs to know about one camera frame.

# warnings: bit flags
uint32 WARN_FORWARD_COLLISION=1     # TTC to the vehicle in the ego lane below threshold
uint32 WARN_LANE_DEPARTURE_LEFT=2
uint32 WARN_LANE_DEPARTURE_RIGHT=4
uint32 WARN_RED_LIGHT=8             # relevant light is red
uint32 WARN_PEDESTRIAN_AHEAD=16     # pedestrian on the road ahead
uint32 WARN_PARTIAL=32              # some inputs for this frame were missing

std_msgs/Header header              # stamp (the source camera stamp) and frame_id
uint8 light_state                   # Detection.LIGHT_* of the relevant traffic light; LIGHT_UNKNOWN = none detected
float32 light_confidence            # [0, 1]
uint8[] signs_ahead                 # Detection.SIGN_* of signs in view, nearest / largest first
bool vehicle_ahead                  # a vehicle with a valid distance is in view
uint32 nearest_track_id             # track of the nearest vehicle; 0 if none
float32 nearest_distance_m          # distance to the nearest vehicle [m]; NaN if none
float32 nearest_ttc_s               # its time to collision [s]; +inf when not closing, NaN if unknown
uint32 warnings                     # WARN_* bit flags
string[] warning_texts              # one human-readable line per active warning
StageLatency[] latency              # per-stage latency from the source stamp
