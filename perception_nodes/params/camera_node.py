"""camera_node's parameters (defaults: config/camera_node.yaml)."""
from perception_nodes.params.schema import AUTOSTART_PARAMS, DIAGNOSTICS_PARAMS, Param

LIVE = False
PARAMS = [
    Param("source", "video file, image folder, /dev/videoN, 'synthetic' or 'test_pattern'", read_only=True,
          type=str),
    Param("seed", "seed of the synthetic source / test pattern", 0, 2**31 - 1, read_only=True, type=int),
    Param("rate", "publish rate [Hz]; 0 = the source's own frame rate (30 Hz when it has none)",
          0.0, 1000.0, read_only=True, type=float),
    Param("loop", "start again at the end of a video file / image folder", read_only=True, type=bool),
    Param("width", "output width [px]; 0 = native (or keep the aspect ratio of height)", 0, 8192, read_only=True,
          type=int),
    Param("height", "output height [px]; 0 = native (or keep the aspect ratio of width)", 0, 8192, read_only=True,
          type=int),
    Param("frame_id", "header.frame_id of the images and camera info", read_only=True, type=str),
    Param("calibration_file", "ROS camera_info YAML; '' = use fx/fy/cx/cy or hfov_deg", read_only=True, type=str),
    Param("fx", "focal length x [px] at the output size; 0 = from hfov_deg", 0.0, 1e6, read_only=True, type=float),
    Param("fy", "focal length y [px]; 0 = fx", 0.0, 1e6, read_only=True, type=float),
    Param("cx", "principal point x [px]; 0 = image centre", 0.0, 1e5, read_only=True, type=float),
    Param("cy", "principal point y [px]; 0 = image centre", 0.0, 1e5, read_only=True, type=float),
    Param("hfov_deg", "horizontal field of view [deg] when no intrinsics are given", 1.0, 179.0, read_only=True,
          type=float),
    Param("wait_for_subscribers", "hold the first frame until this many image subscribers are matched "
          "(0 = start at once); makes a finite source deliver every frame", 0, 100, read_only=True, type=int),
    Param("qos_depth", "history depth of the publishers; 0 = keep all (a slow reliable subscriber "
          "slows the camera down instead of losing frames)", 0, 1000, read_only=True, type=int),
    *AUTOSTART_PARAMS,
    *DIAGNOSTICS_PARAMS,
]
