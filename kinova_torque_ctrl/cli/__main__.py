"""`python -m kinova_torque_ctrl.cli`: the same as `ktc`."""

import sys

from .main import main

sys.exit(main())
