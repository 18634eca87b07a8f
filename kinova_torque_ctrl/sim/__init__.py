"""The MuJoCo plant: the Gen3 built from the controller's URDF plus what the model leaves out.

Layer 4: imports `core`, `model`, `system`, `control` and `interfaces`; never rclpy (the ROS
sim bridge wraps `MujocoPlant`).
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
