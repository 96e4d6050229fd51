# The camera alone: `perception launch` (the default graph). Schema: config/graphs/README.md.
defaults:
  restart: on-failure
  max_restarts: 3
nodes:
  - name: camera
    executable: camera_node
    parameters:
      source: synthetic   # a video file, an image folder, /dev/videoN, synthetic or test_pattern
      rate: 10.0          # the synthetic drive renders 1280x720 in ~120 ms on one core here
