"""Where the package's data (urdf/, config/) lives, however it was installed.

A source checkout and an editable install use the repository folders; `pip install` and
`colcon build` put them under `<prefix>/share/kinova_torque_ctrl` (data_files).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "kinova_torque_ctrl"


def share_dir() -> Path:
    """The folder holding `urdf/` and `config/`."""
    env = os.environ.get("KTC_SHARE_DIR")
    candidates = [Path(env)] if env else []
    candidates.append(Path(__file__).resolve().parents[2])  # source checkout
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(PACKAGE)))
    except Exception:
        pass
    candidates.append(Path(sys.prefix) / "share" / PACKAGE)
    for c in candidates:
        if (c / "urdf" / "gen3.urdf").is_file():
            return c
    raise FileNotFoundError(
        f"cannot find the {PACKAGE} share folder (urdf/gen3.urdf) in any of: "
        + ", ".join(str(c) for c in candidates)
    )


def default_urdf() -> Path:
    return share_dir() / "urdf" / "gen3.urdf"


def config_file(name: str) -> Path:
    return share_dir() / "config" / name


def bags_dir() -> Path:
    """Recordings land in ./bags of the working directory (created on demand)."""
    return Path(os.environ.get("KTC_BAGS_DIR", "bags"))
