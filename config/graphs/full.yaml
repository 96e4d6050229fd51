# The whole perception graph over a recording: `perception run [BAG]` fills in the bag, the
# output paths and the image topic; `perception launch full.yaml` needs `bag` set below (or -p).
# Schema: config/graphs/README.md.
defaults:
  restart: on-failure
  max_restarts: 2
nodes:
  - name: bag_player
    executable: bag_player
    restart: never                 # it exits 0 when the bag has played
    parameters:
      bag: ""                      # perception run: the BAG argument (default: bags/demo_drive)
      rate: 0.0                    # lockstep: as fast as the slowest consumer, no frame dropped
      wait_for: [/perception/scene]
      max_in_flight: 1             # 2 overlaps the stages but drops frames here (measured), so 1
      wait_timeout_s: 10.0
      restamp: true                # stamps = send time, so every stage's latency is real
      min_subscribers: 4           # sgdepth, lane, detection and gui subscribe to the camera
      min_time_reference_subscribers: 1  # the recorder: results for every frame sent
      startup_timeout_s: 120.0     # the networks load first
  - name: sgdepth_node
    executable: sgdepth_node
    parameters: {threads: 1, follow_frames: true}  # the frames detection_node takes, so all results pair
  - name: lane_node
    executable: lane_node
    parameters: {threads: 1, roi_timeout_s: 5.0, follow_frames: true}   # a replay waits for every road mask
  - name: detection_node
    executable: detection_node
    parameters: {threads: 1}       # 2 cores shared by three networks: one thread each
  - name: distance_node
    executable: distance_node
    parameters: {sync_timeout_s: 5.0}  # a replay waits for every frame's depth and lanes (live: 0.3)
  - name: gui_node
    executable: gui_node
    parameters:
      video_path: ""               # perception run: <out>/hud.mp4
      video_fps: 10.0
      sync_timeout_s: 5.0          # every frame drawn with all its results
  - name: recorder
    executable: recorder
    parameters:
      output: ""                   # perception run: <out>/results
      topics: [/perception/depth_seg, /perception/detections, /perception/lanes, /perception/objects,
               /perception/scene, /perception/frames_taken, /bag_player/time_reference, /bag_player/done]
