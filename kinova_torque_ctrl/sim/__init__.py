"""The MuJoCo plant: the Gen3 built from the controller's URDF plus what the model leaves out.

Never imports rclpy (layer rule): the ROS sim bridge wraps `MujocoPlant`.
"""

from .plant import MujocoPlant, PlantDivergedError, PlantState
from .plant_config import PlantConfig, PlantConfigError, replace_config

__all__ = [
    "MujocoPlant",
    "PlantConfig",
    "PlantConfigError",
    "PlantDivergedError",
    "PlantState",
    "replace_config",
]
