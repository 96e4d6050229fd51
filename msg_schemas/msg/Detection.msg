# One detected object, in pixels of the source camera image (not the network input).

# category: the coarse kind of object
uint8 CATEGORY_VEHICLE=0
uint8 CATEGORY_PEDESTRIAN=1
uint8 CATEGORY_TRAFFIC_LIGHT=2
uint8 CATEGORY_TRAFFIC_SIGN=3

# light_state: colour of a traffic light (LIGHT_UNKNOWN for other categories or unclassified)
uint8 LIGHT_UNKNOWN=0
uint8 LIGHT_RED=1
uint8 LIGHT_YELLOW=2
uint8 LIGHT_GREEN=3
uint8 LIGHT_OFF=4

# sign_type: the 15 traffic-sign classes (SIGN_NONE for other categories)
uint8 SIGN_NONE=0
uint8 SIGN_STOP=1
uint8 SIGN_GIVE_WAY=2
uint8 SIGN_NO_LEFT_TURN=3
uint8 SIGN_NO_RIGHT_TURN=4
uint8 SIGN_NO_STOPPING=5
uint8 SIGN_NO_ENTRY=6
uint8 SIGN_AHEAD_ONLY=7
uint8 SIGN_NO_U_TURN=8
uint8 SIGN_SPEED_LIMIT_30=9
uint8 SIGN_SPEED_LIMIT_40=10
uint8 SIGN_SPEED_LIMIT_50=11
uint8 SIGN_SPEED_LIMIT_60=12
uint8 SIGN_SPEED_LIMIT_70=13
uint8 SIGN_SPEED_LIMIT_80=14
uint8 SIGN_SPEED_LIMIT_100=15

float32 x_min             # box left edge [px]
float32 y_min             # box top edge [px]
float32 x_max             # box right edge [px], x_max > x_min
float32 y_max             # box bottom edge [px], y_max > y_min
uint16 class_id           # index into the detector's class list
string label              # detector class name, e.g. "car", "stop"
uint8 category            # CATEGORY_* above
float32 score             # detector confidence (objectness x class score) [0, 1]
uint8 light_state         # LIGHT_* above (after temporal hysteresis when enabled)
float32 light_confidence  # colour classifier probability of light_state [0, 1]; 0 when not classified
uint8 sign_type           # SIGN_* above
