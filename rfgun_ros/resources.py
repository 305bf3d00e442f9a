"""Where the shipped files are: the source tree's ``config/`` or, installed with colcon,
``share/rfgun_ros/config``. Pure module: no rclpy (ament_index_python is optional)."""
from __future__ import annotations

import os
import sys
from pathlib import Path

_PKG_ROOT = Path(__file__).resolve().parent.parent


def share_dir() -> Path:
    """The directory that holds ``config/`` (and ``launch/``)."""
    if (_PKG_ROOT / "config" / "plant_nominal.yaml").is_file():
        return _PKG_ROOT
    try:  # installed package (colcon / ament): share/rfgun_ros
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory("rfgun_ros"))
    except (ImportError, LookupError, OSError):  # no ament index, or package not registered there
        pass
    for prefix in [*os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep), sys.prefix]:
        cand = Path(prefix) / "share" / "rfgun_ros"
        if (cand / "config").is_dir():
            return cand
    return _PKG_ROOT


def config_path(*parts: str) -> Path:
    """Path of a shipped config file, e.g. ``config_path('scenarios', 'default.yaml')``."""
    return share_dir().joinpath("config", *parts)
