"""Where the package's bundled files are: config/ (parameters, lane maps, trained models).

Looked up, in order: the source checkout (an editable or colcon --symlink-install), the ament
index share directory (a colcon / ROS install), and ``<prefix>/share/driving_intention`` (a pip
install of the wheel).
"""
from __future__ import annotations

import sys
from functools import lru_cache
from pathlib import Path

PACKAGE = "driving_intention"
DEFAULT_MODEL = "models/default.npz"          # best on the shared NGSIM data (reads the speed v)
PORTABLE_MODEL = "models/portable.npz"        # without v: for other roads and simulated traffic
DEFAULT_PARAMS = "predictor.yaml"


@lru_cache(maxsize=1)
def config_dir() -> Path:
    here = Path(__file__).resolve().parent
    candidates = [here.parent / "config"]
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory(PACKAGE)) / "config")
    except Exception:  # noqa: BLE001 - no ament index: not a ROS install
        pass
    candidates.append(Path(sys.prefix) / "share" / PACKAGE / "config")
    for c in candidates:
        if (c / DEFAULT_PARAMS).is_file() or (c / DEFAULT_MODEL).is_file():
            return c
    return candidates[0]


def config_file(rel: str) -> Path:
    return config_dir() / rel


def default_model_path() -> Path:
    return config_file(DEFAULT_MODEL)


def portable_model_path() -> Path:
    return config_file(PORTABLE_MODEL)


def resolve(path: str | Path) -> Path:
    """A path as given, or relative to config/ when it does not exist as given."""
    p = Path(path).expanduser()
    if p.exists() or p.is_absolute():
        return p
    c = config_dir() / p
    return c if c.exists() else p
