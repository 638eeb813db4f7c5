"""Reading a lane map file of any kind: the one entry point for the node and the tools.

``load_lane_map(path, origin)``: a Lanelet2 map (``.osm``) through lanelet2_map.read_lanelet2,
projected with the UTM projector of ``origin`` = (latitude, longitude), which such a map needs;
anything else as the YAML / JSON lane map format (LaneMap.load; ``origin`` ignored). A directory is an
Autoware map folder (maps/autoware.read_autoware_map_folder: its projection comes from its
map_projector_info.yaml; ``origin`` ignored). All return a LaneMap with the same repairs of map defects
(lanes.py).
"""
from __future__ import annotations

from pathlib import Path

from .lanes import LaneMap, LaneMapError


def load_lane_map(path: str | Path, origin: tuple[float, float] | None = None) -> LaneMap:
    path = Path(path)
    # --- an Autoware map folder (lanelet2_map.osm + map_projector_info.yaml; origin unused): maps/autoware.py
    if path.is_dir():
        from .maps.autoware import read_autoware_map_folder
        return read_autoware_map_folder(path)
    # ---
    if path.suffix.lower() == ".osm":
        if not path.is_file():
            raise LaneMapError(f"lane map file not found: {path}")
        from .lanelet2_map import read_lanelet2
        return read_lanelet2(path, origin)
    return LaneMap.load(path)
