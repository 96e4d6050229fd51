"""Object / sign detection: letterbox, decoding, NMS, checkpoint converter, pipeline (no rclpy)."""
