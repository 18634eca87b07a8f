"""The applications (layers 7-9): one headless run (`experiment`), the paper's study
(`study`), bag analysis (`analysis`), and the launchers of the ROS graph (`bringup`, `demo`,
`param_client`). The headless ones never import rclpy; the launchers start the nodes as
processes."""
