"""The graph's rclpy nodes (layer 8, one per process), and what they share. The only layer
that runs rclpy: a node decodes, calls one core object, encodes; it holds no control maths
and may import every layer below."""

#: The spin paths a node can run on (`--executor NAME`): ours first, the default.
EXECUTORS = ("lean", "single", "multi", "events")
