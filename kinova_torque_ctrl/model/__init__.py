"""The robot model (layer 2): URDF -> Pinocchio dynamics (M, C, g, J, J̇q̇, tool pose) and the
joint limits. Imports `core` only; never rclpy."""

from .robot_model import (
    JOINT_NAMES,
    NV,
    TOOL_FRAME,
    Dynamics,
    JointLimits,
    ModelError,
    RobotModel,
    urdf_limits,
)

__all__ = ["JOINT_NAMES", "NV", "TOOL_FRAME", "Dynamics", "JointLimits", "ModelError", "RobotModel",
           "urdf_limits"]
