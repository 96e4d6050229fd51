# One lane marking line as a polyline in source-image pixels.

# position: which line this is, relative to the ego vehicle
int8 POSITION_UNKNOWN=0
int8 POSITION_EGO_LEFT=-1     # left boundary of the ego lane
int8 POSITION_EGO_RIGHT=1     # right boundary of the ego lane
int8 POSITION_OUTER_LEFT=-2   # any line further left
int8 POSITION_OUTER_RIGHT=2   # any line further right

geometry_msgs/Point32[] points  # x, y [px], ordered from the bottom of the image upwards; z unused (0)
float32 confidence              # mean key-point confidence of the line [0, 1]
int8 position                   # POSITION_* above
