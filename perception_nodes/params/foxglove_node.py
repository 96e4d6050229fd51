"""foxglove_node's parameters (defaults: config/foxglove_node.yaml)."""
from perception_nodes.params.schema import DIAGNOSTICS_PARAMS, Param

# What the node can serve: camera (JPEG), depth (RawImage 32FC1), hud (JPEG), detections / objects / lanes
# (ImageAnnotations on the camera image), scene (JSON).
CHANNELS = ("camera", "depth", "hud", "detections", "objects", "lanes", "scene")
LIVE = False
PARAMS = [
    Param("host", "address the Foxglove WebSocket server binds to (keep 127.0.0.1 unless you mean it: the "
                  "server has no authentication)", read_only=True, type=str),
    Param("port", "WebSocket port (8765 is Foxglove's default); 0 = any free port (logged)", 0, 65535,
          read_only=True, type=int),
    Param("channels", "what to serve: camera (JPEG), depth (32FC1), hud (JPEG), detections / objects / lanes "
                      "(ImageAnnotations on the camera image), scene (JSON); each ROS topic is subscribed "
                      "only while a Foxglove client subscribes to its channel",
          read_only=True, type=list[str], choices=CHANNELS),
    Param("jpeg_quality", "JPEG quality of the camera and HUD images", 10, 100, read_only=True, type=int),
    Param("mcap_path", "also write what it serves to this MCAP file (Foxglove's schemas: it opens in Foxglove "
                       "with the images and annotations drawn; every topic is then subscribed); '' = off",
          read_only=True, type=str),
    Param("message_backlog", "messages queued per client at most; a slow client loses the oldest", 1, 100000,
          read_only=True, type=int),
    *DIAGNOSTICS_PARAMS,
]
