# A detection with its distance and track.

# distance_status: why distance_m is or is not valid
uint8 DISTANCE_VALID=0
uint8 DISTANCE_NO_DEPTH=1        # no depth for this frame arrived in time
uint8 DISTANCE_NO_PIXELS=2       # box too small or no valid depth pixels inside it
uint8 DISTANCE_NOT_MEASURED=3    # category not measured (only vehicles and pedestrians are)

Detection detection
float32 distance_m               # distance to the object [m] (hierarchical method); NaN when not valid
bool distance_valid              # true when distance_m holds a measurement
uint8 distance_status            # DISTANCE_* above
uint32 track_id                  # stable id across frames; 0 when not tracked
float32 smoothed_distance_m      # distance smoothed along the track [m]; NaN when not valid
float32 range_rate_mps           # d(distance)/dt along the track [m/s], negative when closing; NaN if unknown
float32 ttc_s                    # time to collision [s]; +inf when not closing, NaN if unknown
bool in_ego_lane                 # the object overlaps the ego lane
