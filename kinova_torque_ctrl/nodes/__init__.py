"""The graph's rclpy nodes (one per process), and what they share."""

#: The spin paths a node can run on (`--executor NAME`): ours first, the default.
EXECUTORS = ("lean", "single", "multi", "events")
