"""Autoware's message classes for the Autoware mode of the ROS shell, or one line on how to get them.

autoware_perception_msgs (TrackedObjects in, PredictedObjects out) and autoware_map_msgs
(LaneletMapBin on /map/vector_map) come either from an Autoware install or from `make setup`, which
builds them into .venv from the upstream sources (scripts/setup.sh, stage 4). The rest of the package
works without them, so nothing imports them at module load: `require()` does, when asked.
Part of the ROS shell; the core never imports this module.
"""
from __future__ import annotations

import importlib
from types import SimpleNamespace

PERCEPTION = "autoware_perception_msgs.msg"
MAP = "autoware_map_msgs.msg"
CLASSES = {
    PERCEPTION: ("TrackedObjects", "TrackedObject", "TrackedObjectKinematics", "PredictedObjects",
                 "PredictedObject", "PredictedObjectKinematics", "PredictedPath", "ObjectClassification",
                 "Shape"),
    MAP: ("LaneletMapBin",),
}
HINT = ("Autoware messages (autoware_perception_msgs, autoware_map_msgs) are not importable: run `make setup` "
        "with the vendored sources in ../shared/vendor/autoware_msgs or AUTOWARE_MSGS_DIR=<checkout of "
        "autowarefoundation/autoware_msgs>, or source an Autoware install")

_import = importlib.import_module     # the one importer; tests replace it


def require() -> SimpleNamespace:
    """The message classes by name (``require().TrackedObjects``); RuntimeError (one line) when absent."""
    found = {}
    for module_name, names in CLASSES.items():
        try:
            module = _import(module_name)
            for name in names:
                found[name] = getattr(module, name)
        except (ImportError, AttributeError) as exc:
            detail = " ".join(str(exc).split())
            raise RuntimeError(f"{HINT} ({module_name}: {detail})") from exc
    return SimpleNamespace(**found)


def lanelet_map_bin():
    """autoware_map_msgs/LaneletMapBin alone (the node's vector_map_topic); RuntimeError (one line) when absent."""
    try:
        return getattr(_import(MAP), "LaneletMapBin")
    except (ImportError, AttributeError) as exc:
        detail = " ".join(str(exc).split())
        raise RuntimeError(f"{HINT} ({MAP}: {detail})") from exc


def available() -> bool:
    """Whether `require()` would succeed."""
    try:
        require()
    except RuntimeError:
        return False
    return True
