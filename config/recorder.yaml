recorder:
  ros__parameters:
    topics:                        # topics to record; their types are discovered from the graph
      - /perception/depth_seg
      - /perception/detections
      - /perception/lanes
      - /perception/objects
      - /perception/scene
    output: ""                     # bag directory to create; "" = recording_<YYYYmmdd_HHMMSS> here
    storage: mcap                  # mcap | sqlite3
    queue_depth: 100               # per-topic subscription queue (reliable): room for bursts
