"""Every test run stays on loopback, in a DDS domain of its own; every test draws its own
random numbers (`seed`, `rng`)."""

import os
import sys
import zlib

import numpy as np
import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "42")
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
# The PyPI wheels keep the ament index (message definitions) under the virtualenv's share/.
_prefix = sys.prefix
if _prefix not in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(
        p for p in (_prefix, os.environ.get("AMENT_PREFIX_PATH", "")) if p
    )

# In-process contexts (parameter clients, probes) use the nodes' transport: UDP on loopback.
from kinova_torque_ctrl.system.dds import choose_transport  # noqa: E402

choose_transport(os.environ)


@pytest.fixture
def seed(request: pytest.FixtureRequest) -> int:
    """This test's own seed, from its node id (file, name and parameters): its draws are the
    same whichever other tests run, and in whatever order."""
    return zlib.crc32(request.node.nodeid.encode())


@pytest.fixture
def rng(seed: int) -> np.random.Generator:
    """A generator of this test's own (see `seed`)."""
    return np.random.default_rng(seed)
