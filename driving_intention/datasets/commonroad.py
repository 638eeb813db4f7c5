"""CommonRoad scenario XML (format versions 2018b and 2020a) -> `Scene` with its lanelet map.

Parsed with the standard library. What is read:

* lanelets: ``leftBound`` / ``rightBound`` points, ``adjacentLeft`` / ``adjacentRight`` (only
  with ``drivingDir="same"``: an oncoming lane is no lane-change target), ``successor`` /
  ``predecessor``. Each lanelet becomes one lane of the `LaneMap`.
* dynamic obstacles: 2018b ``<obstacle>`` with ``<role>dynamic</role>``, 2020a
  ``<dynamicObstacle>``; their rectangle shape, ``initialState`` and ``trajectory`` states with
  exact position / orientation / time / velocity. Time = time step x ``timeStepSize``.

Anything else (traffic signs, planning problems, static obstacles) is ignored. A state with an
uncertain (interval or shape) position, or a missing field, is an error naming file and obstacle.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..lanes import Lane, LaneMap, LaneMapError
from ..tracks import Scene, Track, TrackError

SUPPORTED_VERSIONS = ("2018b", "2020a")


class CommonRoadError(ValueError):
    """A CommonRoad file that cannot be read; the message names the file and the place."""


def is_commonroad_file(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            head = f.read(2048)
    except OSError:
        return False
    return b"<commonRoad" in head


def _float(el, path, what):
    if el is None or el.text is None:
        raise CommonRoadError(f"{path}: {what} is missing")
    try:
        v = float(el.text)
    except ValueError:
        raise CommonRoadError(f"{path}: {what} is not a number: {el.text!r}") from None
    if not np.isfinite(v):
        raise CommonRoadError(f"{path}: {what} is not a finite number: {el.text!r}")
    return v


def _points(bound, path, what):
    if bound is None:
        raise CommonRoadError(f"{path}: {what} is missing")
    pts = []
    for k, p in enumerate(bound.findall("point")):
        pts.append((_float(p.find("x"), path, f"{what} point {k} x"), _float(p.find("y"), path, f"{what} point {k} y")))
    if len(pts) < 2:
        raise CommonRoadError(f"{path}: {what} has {len(pts)} point(s), needs at least 2")
    return pts


def _exact(state, tag, path, where):
    el = state.find(tag)
    if el is None:
        raise CommonRoadError(f"{path}: {where}: <{tag}> is missing")
    ex = el.find("exact")
    if ex is None:
        raise CommonRoadError(f"{path}: {where}: <{tag}> has no <exact> value (uncertain states are not supported)")
    return _float(ex, path, f"{where} <{tag}>")


def _state(state, path, where):
    pos = state.find("position")
    if pos is None:
        raise CommonRoadError(f"{path}: {where}: <position> is missing")
    pt = pos.find("point")
    if pt is None:
        raise CommonRoadError(f"{path}: {where}: only exact <point> positions are supported")
    x = _float(pt.find("x"), path, f"{where} position x")
    y = _float(pt.find("y"), path, f"{where} position y")
    step = _exact(state, "time", path, where)
    heading = _exact(state, "orientation", path, where)
    speed = _exact(state, "velocity", path, where)
    return step, x, y, heading, speed


def read_lane_map(root, path, name: str) -> LaneMap:
    lanes = []
    for el in root.findall("lanelet"):
        lid = el.get("id")
        if lid is None:
            raise CommonRoadError(f"{path}: a <lanelet> has no id")
        left = _points(el.find("leftBound"), path, f"lanelet {lid} leftBound")
        right = _points(el.find("rightBound"), path, f"lanelet {lid} rightBound")

        def adj(tag):
            a = el.find(tag)
            if a is None or a.get("ref") is None:
                return None
            if (a.get("drivingDir") or "same") != "same":
                return None
            return a.get("ref")

        succ = [s.get("ref") for s in el.findall("successor") if s.get("ref") is not None]
        pred = [p.get("ref") for p in el.findall("predecessor") if p.get("ref") is not None]
        lanes.append(Lane(lid, left, right, adj("adjacentLeft"), adj("adjacentRight"), succ, pred))
    if not lanes:
        raise CommonRoadError(f"{path}: no <lanelet> elements")
    ids = {l.lane_id for l in lanes}
    for l in lanes:  # references to lanelets outside the file are dropped, not fatal
        l.left_neighbour = l.left_neighbour if l.left_neighbour in ids else None
        l.right_neighbour = l.right_neighbour if l.right_neighbour in ids else None
        l.successors = [s for s in l.successors if s in ids]
        l.predecessors = [p for p in l.predecessors if p in ids]
    try:
        return LaneMap(lanes, frame_id="map", name=name)
    except LaneMapError as exc:
        raise CommonRoadError(f"{path}: lanelet network: {exc}") from None


def read_scene(path: str | Path) -> Scene:
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise CommonRoadError(f"{path}: malformed XML ({exc})") from None
    except (OSError, LookupError, UnicodeError) as exc:
        raise CommonRoadError(f"{path}: cannot read ({type(exc).__name__}: {exc})") from None
    if root.tag != "commonRoad":
        raise CommonRoadError(f"{path}: root element is <{root.tag}>, not <commonRoad>")
    version = root.get("commonRoadVersion")
    if version not in SUPPORTED_VERSIONS:
        raise CommonRoadError(f"{path}: commonRoadVersion {version!r} is not supported "
                              f"(supported: {', '.join(SUPPORTED_VERSIONS)})")
    dt = root.get("timeStepSize")
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise CommonRoadError(f"{path}: timeStepSize {dt!r} is not a number") from None
    if not dt > 0:
        raise CommonRoadError(f"{path}: timeStepSize must be positive, got {dt}")
    scene_id = root.get("benchmarkID") or path.stem
    lane_map = read_lane_map(root, path, name=f"CommonRoad {scene_id}")

    obstacles = []
    for ob in root.findall("obstacle"):  # 2018b
        role = ob.findtext("role")
        if role is not None and role.strip() == "dynamic":
            obstacles.append(ob)
    obstacles += root.findall("dynamicObstacle")  # 2020a
    tracks = []
    for ob in obstacles:
        oid = ob.get("id")
        where = f"obstacle {oid}"
        rect = ob.find("shape/rectangle")
        if rect is None:
            raise CommonRoadError(f"{path}: {where}: only rectangle shapes are supported")
        length = _float(rect.find("length"), path, f"{where} length")
        width = _float(rect.find("width"), path, f"{where} width")
        states = []
        init = ob.find("initialState")
        if init is None:
            raise CommonRoadError(f"{path}: {where}: <initialState> is missing")
        states.append(_state(init, path, f"{where} initialState"))
        for k, st in enumerate(ob.findall("trajectory/state")):
            states.append(_state(st, path, f"{where} trajectory state {k}"))
        a = np.array(states, dtype=np.float64)
        a = a[np.argsort(a[:, 0], kind="stable")]
        steps = a[:, 0]
        if np.any(np.diff(steps) <= 0):
            raise CommonRoadError(f"{path}: {where}: repeated time steps")
        try:
            tracks.append(Track(oid, steps * dt, a[:, 1], a[:, 2], a[:, 3], a[:, 4], length, width))
        except TrackError as exc:
            raise CommonRoadError(f"{path}: {where}: {exc}") from None
    return Scene(scene_id=scene_id, tracks=tracks, lane_map=lane_map, group=scene_id,
                 source=str(path), dt=dt, meta={"format": "commonroad", "version": version})
