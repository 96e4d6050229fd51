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
    compression: zstd              # MCAP chunk compression: zstd | lz4 | none (sqlite3: never compressed)
    flush_interval_s: 0.5          # a message waits at most this long before it is in the file (kill -9 loses less)
    max_bag_size: 0                # bytes; a new file once the current one is this big; 0 = never
    max_bag_duration: 0            # seconds; a new file once the current one spans this long; 0 = never
    queue_depth: 100               # per-topic subscription queue (reliable): room for bursts
    diagnostics_budget_ms: 0.0     # /diagnostics: a message's write time p50 over this WARN, over 2x ERROR; 0 = none
    diagnostics_stale_s: 10.0      # /diagnostics: STALE after this long without a message
