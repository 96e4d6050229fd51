bag_player:
  ros__parameters:
    bag: ""                        # rosbag2 directory (or .mcap / .db3 file); required
    topic: ""                      # image topic in the bag; "" = the bag's only Image / CompressedImage topic
    output_topic: camera/image_raw
    camera_info_topic: camera/camera_info  # the bag's CameraInfo (or the frame size only) with each frame; "" = off
    rate: 1.0                      # 1 = recorded rate, 2 = twice as fast, 0 = no pacing
    wait_for: [""]                 # lockstep: topics that must answer each frame's stamp before the next ("" = none)
    max_in_flight: 1               # lockstep: frames sent but unanswered at most (2: stages overlap, still no drop)
    wait_timeout_s: 10.0           # longest lockstep wait per frame
    max_consecutive_timeouts: 5    # lockstep: give up (exit 1) after this many unanswered frames in a row; 0 = never
    restamp: false                 # false: keep the recorded header stamps; true: stamp with the current time
    loop: false
    start_offset_s: 0.0            # skip this much of the bag's start
    max_frames: 0                  # play at most this many frames per pass (0 = all)
    publish_clock: false           # publish rosgraph_msgs/Clock on /clock (the sent frame's stamp) for use_sim_time
    min_subscribers: 0             # wait until the output topic has this many subscribers before the first frame
    min_time_reference_subscribers: 0  # ... and /bag_player/time_reference this many (a recorder)
    startup_timeout_s: 30.0        # longest wait for subscribers / wait_for publishers before starting anyway
    done_topic: /bag_player/done   # std_msgs/Empty (transient local) once the bag has played
    exit_when_done: true           # exit with code 0 after the last frame (ignored when looping)
    diagnostics_budget_ms: 0.0     # /diagnostics: a frame's decoding + publishing p50 over this WARN, over 2x ERROR; 0 = none
    diagnostics_stale_s: 10.0      # /diagnostics: STALE after this long without a frame read (a lockstep wait counts)
