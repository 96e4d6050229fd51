"""bag_player's parameters (defaults: config/bag_player.yaml; the node: nodes/bag_player.py)."""
from perception_nodes.params.schema import DIAGNOSTICS_PARAMS, Param

LIVE = False
PARAMS = [
    Param("bag", "rosbag2 bag directory (or a .mcap / .db3 file) to play", read_only=True, type=str),
    Param("topic", "image topic in the bag; empty: the bag's only Image / CompressedImage topic", type=str),
    Param("output_topic", "topic the frames are published on (sensor_msgs/Image bgr8)", type=str),
    Param("camera_info_topic", "CameraInfo with each frame (the bag's own if it has one, else the frame size "
          "only); '' = off", type=str),
    Param("rate", "playback speed: 1 recorded rate, 2 twice as fast, 0 no pacing", 0.0, 1000.0, type=float),
    Param("wait_for", "lockstep: topics that must publish each frame's stamp before the next frame; '' = none",
          type=list[str]),
    Param("max_in_flight", "lockstep: frames sent but not yet answered, at most (2 lets the stages overlap; "
          "drop-free only when the wait_for answer comes from a later stage than every camera consumer)",
          1, 1000, type=int),
    Param("wait_timeout_s", "longest lockstep wait per frame [s]", 0.0, 3600.0, type=float),
    Param("max_consecutive_timeouts", "lockstep: fail (exit 1) after this many frames in a row got no answer; "
          "0 = never", 0, 1000000, type=int),
    Param("restamp", "stamp frames with the current time instead of keeping the recorded stamps", type=bool),
    Param("loop", "play the bag again and again", type=bool),
    Param("start_offset_s", "skip this many seconds from the start of the bag", 0.0, 1e7, type=float),
    Param("max_frames", "play at most this many frames per pass; 0 = all", 0, 100000000, type=int),
    Param("publish_clock", "publish rosgraph_msgs/Clock on /clock (each frame's stamp) for use_sim_time", type=bool),
    Param("min_subscribers", "wait for this many subscribers on the output topic before starting", 0, 100, type=int),
    Param("min_time_reference_subscribers", "also wait for this many on /bag_player/time_reference (a recorder "
                                            "that must see every frame)", 0, 100, type=int),
    Param("startup_timeout_s", "longest wait for subscribers / wait_for publishers before starting [s]",
          0.0, 3600.0, type=float),
    Param("done_topic", "std_msgs/Empty published (transient local) once the bag has played", type=str),
    Param("exit_when_done", "exit with code 0 after the last frame (ignored when looping)", type=bool),
    *DIAGNOSTICS_PARAMS,
]
