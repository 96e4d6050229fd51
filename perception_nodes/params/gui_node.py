"""gui_node's parameters (defaults: config/gui_node.yaml)."""
from perception_nodes.params.schema import (
    AUTOSTART_PARAMS,
    DIAGNOSTICS_PARAMS,
    EGO_MASK_FRAMES_PARAM,
    EGO_MASK_PARAM,
    Param,
)

LIVE = False
PARAMS = [
    Param("use_objects", "wait for /perception/objects", read_only=True, type=bool),
    Param("use_lanes", "wait for /perception/lanes", read_only=True, type=bool),
    Param("use_depth_seg", "wait for /perception/depth_seg (sidewalk tint)", read_only=True, type=bool),
    Param("use_scene", "wait for /perception/scene (panel)", read_only=True, type=bool),
    Param("sync_timeout_s", "safety net: after the image, wait this long for results that are neither in nor "
                            "known not to come (longer when they have lately lagged more), then draw it PARTIAL [s]",
          0.0, 10.0, read_only=True, type=float),
    Param("draw_untaken", "also draw the frames detection_node did not take (no results: the bare image, "
                          "marked PARTIAL)", read_only=True, type=bool),
    Param("max_pending", "frames waiting for their results at most", 1, 1000, read_only=True, type=int),
    Param("video_path", "write the HUD to this MP4 (mp4v); '' = off", read_only=True, type=str),
    Param("video_fps", "frame rate written into the MP4", 0.1, 240.0, read_only=True, type=float),
    Param("live_port", "serve the live page on this port; 0 = off", 0, 65535, read_only=True, type=int),
    Param("live_host", "address the live page binds to (keep 127.0.0.1 unless you mean it)", read_only=True,
          type=str),
    Param("live_max_clients", "live page: concurrent requests at most", 1, 256, read_only=True, type=int),
    Param("jpeg_quality", "live page JPEG quality", 10, 100, read_only=True, type=int),
    Param("safe_zone_m", "no vehicle nearer than this -> 'SAFE ZONE' in the panel [m]", 0.0, 1000.0,
          read_only=True, type=float),
    EGO_MASK_PARAM,
    EGO_MASK_FRAMES_PARAM,
    *AUTOSTART_PARAMS,
    *DIAGNOSTICS_PARAMS,
]
