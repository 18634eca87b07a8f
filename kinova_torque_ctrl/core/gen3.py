"""The Kinova Gen3 7-DoF arm's fixed facts, for every layer: its joint count and joint names.

Base layer: imports nothing of the package, so that any module can take them from here.
"""

from __future__ import annotations

#: The Gen3's joint count (7 actuators, device ids 1..7).
NV = 7
#: Its joints' names, base to tool, as in urdf/gen3.urdf and on /joint_states.
JOINT_NAMES: tuple[str, ...] = tuple(f"joint_{i}" for i in range(1, NV + 1))
