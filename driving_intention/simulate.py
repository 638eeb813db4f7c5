"""Simulated highway traffic from Eclipse SUMO: the scenario generator, the run, the output folder.

This module owns the SUMO scenario (a ~2.2 km three-lane motorway with an on-ramp and its
acceleration lane, a gentle bend, a deceleration lane and an off-ramp; mixed vehicle types with
varied driver parameters; the sublane model so a lane change is seconds of lateral motion), the
conversion of the SUMO network into a `LaneMap`, and the stepping through libsumo
(`Simulation`, also used live by ros/sumo_feed.py). Every SUMO input file is generated at run
time into the output folder.

Output folder of `simulate` (read by datasets/sumo.py):

* ``sumo_scene.json``  -- format marker and run record (seed, minutes, dt, time base, counts)
* ``lanes.yaml``       -- the lane map (LaneMap YAML format, frame "map")
* ``trajectories.csv`` -- one row per vehicle per 0.1 s step (see `TRAJECTORY_COLUMNS`)
* ``vehicles.csv``     -- one row per vehicle: vType, class, route, departure, size
* ``README.txt``, and the generated SUMO files under ``sumo/``

Coordinates are SUMO's network coordinates (x east, y north, metres). Positions are vehicle
centres (SUMO reports the front bumper), headings radians counter-clockwise from +x, times
stamps = simulation time + `TIME_BASE`.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .lanes import Lane, LaneMap

FORMAT = "driving_intention/sumo"
VERSION = 1
DT = 0.1
# stamps = sim time + this: a multiple of 0.5 s (the window grid), never zero; kept below ~8e6 s so
# that float spacing (1.2e-10 s here, 2.4e-7 s at epoch-like 1.7e9) stays below the 1e-9 s
# tolerance of windows.smooth_track, which then averages the same states offline as the node does
TIME_BASE = 1_000_000.0
LATERAL_RESOLUTION = 0.8
LANE_WIDTH = 3.5
MAIN_SPEED = 33.33                 # 120 km/h
RAMP_SPEED = 22.22                 # 80 km/h
TELEPORT_S = 120                   # a vehicle stuck this long is teleported (its track ends)

TRAJECTORY_FILE = "trajectories.csv"
SCENE_FILE = "sumo_scene.json"
LANES_FILE = "lanes.yaml"
VEHICLES_FILE = "vehicles.csv"
TRAJECTORY_COLUMNS = ("t", "id", "x", "y", "heading", "speed", "length", "width", "sumo_lane", "sumo_lane_index")

# demand in vehicles per hour for each route
ROUTES = {
    "through": ("A B C D E", 2700.0),
    "exit": ("A B C D rout", 650.0),
    "merge": ("rin B C D E", 600.0),
    "merge_exit": ("rin B C D rout", 90.0),
}


class SimulationError(RuntimeError):
    """SUMO could not build or run the scenario."""


@dataclass(frozen=True)
class Road:
    """The scenario's road: main lanes, speed limit, the bend's lateral excursion, ramps, traffic demand.

    The default is the demo's motorway (three lanes, 120 km/h, an 18 m bend, on- and off-ramp, the
    base demand of `ROUTES`). ``demand`` scales the base demand, which is also scaled by lanes / 3 (the
    same traffic density per lane); without ramps all of it is through traffic."""

    lanes: int = 3
    speed_kmh: float = 120.0
    bend_m: float = 18.0
    ramps: bool = True
    demand: float = 1.0

    def __post_init__(self):
        if not (isinstance(self.lanes, int) and 1 <= self.lanes <= 6):
            raise ValueError(f"lanes must be an integer in 1..6, got {self.lanes!r}")
        if not (math.isfinite(self.speed_kmh) and 30 <= self.speed_kmh <= 200):
            raise ValueError(f"speed_kmh must be in [30, 200], got {self.speed_kmh!r}")
        if not (math.isfinite(self.bend_m) and 0 <= self.bend_m <= 100):
            raise ValueError(f"bend_m must be in [0, 100], got {self.bend_m!r}")
        if not (math.isfinite(self.demand) and 0 < self.demand <= 5):
            raise ValueError(f"demand must be in (0, 5], got {self.demand!r}")

    @property
    def speed_mps(self) -> float:
        return round(self.speed_kmh / 3.6, 2)

    def routes(self) -> dict:
        """route id -> (edges, vehicles per hour)."""
        f = self.demand * self.lanes / 3.0
        if self.ramps:
            return {k: (e, v * f) for k, (e, v) in ROUTES.items()}
        return {"through": (ROUTES["through"][0], f * sum(v for _, v in ROUTES.values()))}

    def to_dict(self) -> dict:
        return {"lanes": self.lanes, "speed_kmh": self.speed_kmh, "bend_m": self.bend_m, "ramps": self.ramps,
                "demand": self.demand}

    def describe(self) -> str:
        return (f"{self.lanes} lanes, {self.speed_kmh:g} km/h, bend {self.bend_m:g} m, "
                f"{'ramps' if self.ramps else 'no ramps'}, demand x{self.demand:g}")


DEFAULT_ROAD = Road()


# ---------------------------------------------------------------------- SUMO tools
def sumo_home() -> Path:
    import sumo
    return Path(sumo.SUMO_HOME)


def sumo_binary(name: str) -> str:
    exe = sumo_home() / "bin" / name
    if not exe.exists():
        raise SimulationError(f"SUMO tool {name} not found at {exe} (pip install eclipse-sumo)")
    return str(exe)


def sumo_version() -> str:
    try:
        import libsumo
        return str(libsumo.getVersion()[1])
    except Exception:  # noqa: BLE001 - version is informative only
        import sumo
        return f"SUMO {sumo.__version__}"


# ---------------------------------------------------------------------- scenario files
def _shape(pts) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in pts)


def _bend(x0: float, x1: float, height: float, n: int = 25):
    """Left-border points of a gentle S-free bend: y = height * (1 - cos(2 pi u)) / 2."""
    u = np.linspace(0.0, 1.0, n)
    return list(zip(x0 + (x1 - x0) * u, height * (1 - np.cos(2 * np.pi * u)) / 2))


def write_network(folder: Path, road: Road = DEFAULT_ROAD) -> Path:
    """Plain-XML nodes/edges/connections, then netconvert -> highway.net.xml."""
    folder.mkdir(parents=True, exist_ok=True)
    W = LANE_WIDTH
    n = road.lanes
    v = road.speed_mps
    nodes = {"n0": (0, 0), "n1": (600, 0), "n2": (900, 0), "n3": (1500, 0), "n4": (1750, 0), "n5": (2200, 0)}
    bend = _bend(900, 1500, road.bend_m) if road.bend_m > 0 else None
    r = 1 if road.ramps else 0          # the acceleration / deceleration lane (lane 0 of B and D)
    edges = [  # id, from, to, lanes, speed, shape (left border; spreadType right)
        ("A", "n0", "n1", n, v, None),
        ("B", "n1", "n2", n + r, v, None),           # lane 0: acceleration lane of the on-ramp
        ("C", "n2", "n3", n, v, bend),
        ("D", "n3", "n4", n + r, v, None),           # lane 0: deceleration lane of the off-ramp
        ("E", "n4", "n5", n, v, None),
    ]
    conns = ([("A", i, "B", i + r) for i in range(n)] + ([("rin", 0, "B", 0)] if r else [])
             + [("B", i + r, "C", i) for i in range(n)]
             + [("C", i, "D", i + r) for i in range(n)]
             + [("D", i + r, "E", i) for i in range(n)] + ([("D", 0, "rout", 0)] if r else []))
    if road.ramps:
        nodes.update({"r0": (250, -75), "r1": (2100, -75)})
        ramp_y = -n * W      # the ramps' left border meets the right border of the main lanes
        u = np.linspace(0.0, 1.0, 15)
        rin = list(zip(250 + 350 * u, ramp_y - (75 + ramp_y) * (1 - u) ** 3))
        rout = list(zip(1750 + 350 * u, ramp_y - (75 + ramp_y) * u ** 3))
        edges += [("rin", "r0", "n1", 1, RAMP_SPEED, rin), ("rout", "n4", "r1", 1, RAMP_SPEED, rout)]
    nod = ["<nodes>"] + [f'  <node id="{k}" x="{x}" y="{y}"/>' for k, (x, y) in nodes.items()] + ["</nodes>"]
    edg = ["<edges>"]
    for eid, a, b, nl, sp, shape in edges:
        s = f' shape="{_shape(shape)}"' if shape else ""
        edg.append(f'  <edge id="{eid}" from="{a}" to="{b}" numLanes="{nl}" speed="{sp}" width="{W}"{s}/>')
    edg.append("</edges>")
    con = ["<connections>"] + [f'  <connection from="{a}" to="{b}" fromLane="{i}" toLane="{j}"/>'
                               for a, i, b, j in conns] + ["</connections>"]
    for name, lines in (("highway.nod.xml", nod), ("highway.edg.xml", edg), ("highway.con.xml", con)):
        (folder / name).write_text("\n".join(lines) + "\n")
    net = folder / "highway.net.xml"
    cmd = [sumo_binary("netconvert"), "--node-files", "highway.nod.xml", "--edge-files", "highway.edg.xml",
           "--connection-files", "highway.con.xml", "--output-file", net.name,
           "--offset.disable-normalization", "true", "--no-turnarounds", "true", "--xml-validation", "never",
           "--no-warnings", "true"]
    r = subprocess.run(cmd, cwd=folder, capture_output=True, text=True)
    if r.returncode != 0 or not net.is_file():
        raise SimulationError(f"netconvert failed ({r.returncode}): {(r.stderr or r.stdout).strip()[-2000:]}")
    return net


def vehicle_types(rng: np.random.Generator) -> list[dict]:
    """Varied vTypes (cars, vans, trucks, coaches) with their share of the traffic."""
    u = rng.uniform
    types = []
    for i in range(12):   # cars: driver styles from calm to sporty
        sport = u(0, 1)
        types.append(dict(
            id=f"car{i:02d}", vClass="passenger", probability=0.72 / 12, length=u(3.9, 5.1), width=u(1.65, 1.95),
            minGap=u(2.0, 3.0), accel=u(2.2, 3.4), decel=4.5, sigma=u(0.2, 0.6), tau=u(0.9, 1.5) - 0.3 * sport,
            maxSpeed=u(38, 50), speedFactor=f"normc({0.98 + 0.14 * sport:.3f},0.08,0.75,1.4)",
            lcStrategic=u(0.5, 2.0), lcCooperative=u(0.4, 1.0), lcSpeedGain=0.6 + 2.4 * sport,
            lcKeepRight=u(0.4, 2.0), lcAssertive=u(1.0, 2.0), lcImpatience=u(0.0, 0.8), lcSublane=u(1.0, 2.0),
            maxSpeedLat=u(0.8, 1.4), lcAccelLat=u(0.8, 1.3)))
    for i in range(3):    # vans
        types.append(dict(
            id=f"van{i}", vClass="delivery", probability=0.10 / 3, length=u(5.3, 6.8), width=u(1.95, 2.15),
            minGap=2.5, accel=u(1.8, 2.5), decel=4.0, sigma=0.5, tau=1.1, maxSpeed=u(36, 44),
            speedFactor="normc(1.0,0.08,0.8,1.25)", lcStrategic=u(0.8, 1.5), lcCooperative=u(0.5, 1.0),
            lcSpeedGain=u(0.8, 1.8), lcKeepRight=u(0.8, 1.5), lcAssertive=1.3, lcImpatience=0.3, lcSublane=u(1.0, 1.6),
            maxSpeedLat=u(0.8, 1.1), lcAccelLat=1.0))
    for i in range(4):    # trucks
        types.append(dict(
            id=f"truck{i}", vClass="truck", probability=0.15 / 4, length=u(10.0, 18.0), width=2.55,
            minGap=3.0, accel=u(0.9, 1.3), decel=3.5, sigma=0.4, tau=1.4, maxSpeed=u(24.0, 25.5),
            speedFactor="normc(1.0,0.04,0.9,1.1)", lcStrategic=u(1.0, 2.0), lcCooperative=u(0.8, 1.0),
            lcSpeedGain=u(0.2, 0.8), lcKeepRight=u(1.5, 3.0), lcAssertive=1.0, lcImpatience=0.1, lcSublane=u(1.0, 1.5),
            maxSpeedLat=u(0.5, 0.8), lcAccelLat=0.6))
    types.append(dict(
        id="coach", vClass="coach", probability=0.03, length=u(12.0, 14.5), width=2.55, minGap=3.0, accel=1.2,
        decel=4.0, sigma=0.3, tau=1.3, maxSpeed=27.8, speedFactor="normc(1.0,0.03,0.9,1.05)", lcStrategic=1.0,
        lcCooperative=0.9, lcSpeedGain=0.6, lcKeepRight=1.5, lcAssertive=1.0, lcImpatience=0.1, lcSublane=1.2,
        maxSpeedLat=0.7, lcAccelLat=0.7))
    for t in types:
        t.update(lcModel="SL2015", latAlignment="center", minGapLat=0.6, carFollowModel="Krauss")
    return types


def write_routes(folder: Path, end_s: float, rng: np.random.Generator, demand: float = 1.0,
                 road: Road = DEFAULT_ROAD) -> Path:
    lines = ["<routes>", '  <vTypeDistribution id="mix">']
    for t in vehicle_types(rng):
        attrs = " ".join(f'{k}="{v:.4g}"' if isinstance(v, float) else f'{k}="{v}"' for k, v in t.items())
        lines.append(f"    <vType {attrs}/>")
    lines.append("  </vTypeDistribution>")
    routes = road.routes()
    for rid, (edges, _) in routes.items():
        lines.append(f'  <route id="{rid}" edges="{edges}"/>')
    for rid, (edges, per_hour) in routes.items():
        rate = demand * per_hour / 3600.0
        lines.append(f'  <flow id="{rid}" type="mix" route="{rid}" begin="0" end="{end_s:.1f}" '
                     f'period="exp({rate:.6f})" departLane="random" departSpeed="max" departPosLat="center"/>')
    lines.append("</routes>")
    path = folder / "highway.rou.xml"
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------------- network -> lane map
def _parse_shape(text: str) -> np.ndarray:
    return np.array([[float(v) for v in p.split(",")[:2]] for p in text.split()], dtype=np.float64)


def _offset(poly: np.ndarray, d: float) -> np.ndarray:
    """The polyline moved d metres to its left (negative: right), mitred at the vertices."""
    seg = np.diff(poly, axis=0)
    seg /= np.maximum(np.hypot(seg[:, 0], seg[:, 1]), 1e-12)[:, None]
    nrm = np.c_[-seg[:, 1], seg[:, 0]]
    vn = np.vstack([nrm[:1], nrm[:-1] + nrm[1:], nrm[-1:]])
    vn /= np.maximum(np.hypot(vn[:, 0], vn[:, 1]), 1e-12)[:, None]
    # miter length: 1 / cos(half the turn), capped
    cosh = np.ones(len(poly))
    cosh[1:-1] = np.clip(np.sum(vn[1:-1] * nrm[:-1], axis=1), 0.5, 1.0)
    return poly + vn * (d / cosh)[:, None]


def _dedupe(poly: np.ndarray) -> np.ndarray:
    keep = np.ones(len(poly), bool)
    keep[1:] = np.hypot(*np.diff(poly, axis=0).T) > 1e-6
    return poly[keep]


def lane_map_from_net(net_path: Path, name: str = "SUMO highway (driving-intention simulate)") -> LaneMap:
    """One map lane per SUMO lane of a normal edge; a lane with a single connection carries the
    junction's internal lane(s) up to its successor, so crossing a junction is no lane change and
    stays on the map. Lane i's left neighbour is lane i + 1 of its edge (SUMO lane 0 is the
    rightmost); bounds are the centre line offset by half the lane width."""
    root = ET.parse(net_path).getroot()
    shapes, widths, edge_lanes = {}, {}, {}
    for e in root.findall("edge"):
        internal = e.get("function") == "internal"
        for ln in e.findall("lane"):
            lid = ln.get("id")
            shapes[lid] = _parse_shape(ln.get("shape"))
            widths[lid] = float(ln.get("width", 3.2))
            if not internal:
                edge_lanes.setdefault(e.get("id"), []).append((int(ln.get("index")), lid))
    out: dict[str, list[tuple[str, str]]] = {}   # lane -> [(via, target lane)]
    for c in root.findall("connection"):
        src = f"{c.get('from')}_{c.get('fromLane')}"
        out.setdefault(src, []).append((c.get("via") or "", f"{c.get('to')}_{c.get('toLane')}"))

    def chain(via: str) -> list[str]:
        lanes = []
        while via and via not in lanes:
            lanes.append(via)
            nxt = [v for v, _ in out.get(via, []) if v]
            via = nxt[0] if nxt else ""
        return lanes

    lanes = []
    extra = []
    for eid, members in sorted(edge_lanes.items()):
        members.sort()
        ids = [lid for _, lid in members]
        for k, lid in enumerate(ids):
            poly = shapes[lid]
            succ = []
            conns = out.get(lid, [])
            if len(conns) == 1:
                for v in chain(conns[0][0]):
                    poly = np.vstack([poly, shapes[v]])
                succ = [conns[0][1]]
            else:   # a split: internal lanes become lanes of their own
                for via, target in conns:
                    vs = chain(via)
                    if not vs:
                        succ.append(target)
                        continue
                    succ.append(vs[0])
                    for a, b in zip(vs, vs[1:] + [target]):
                        extra.append((a, b))
            poly = _dedupe(poly)
            w = widths[lid]
            lanes.append(Lane(lid, _offset(poly, w / 2), _offset(poly, -w / 2),
                              left_neighbour=ids[k + 1] if k + 1 < len(ids) else None,
                              right_neighbour=ids[k - 1] if k > 0 else None, successors=succ))
    for a, b in extra:
        poly = _dedupe(shapes[a])
        lanes.append(Lane(a, _offset(poly, widths[a] / 2), _offset(poly, -widths[a] / 2), successors=[b]))
    by_id = {ln.lane_id: ln for ln in lanes}
    for ln in lanes:
        for s in ln.successors:
            if ln.lane_id not in by_id[s].predecessors:
                by_id[s].predecessors.append(ln.lane_id)
    return LaneMap(lanes, frame_id="map", name=name)


# ---------------------------------------------------------------------- running SUMO
@dataclass
class VehicleInfo:
    vehicle_id: str
    type_id: str
    vclass: str
    route: str
    depart: float
    length: float
    width: float


@dataclass
class Frame:
    """All vehicles on the road after one step (arrays of equal length; positions = centres)."""

    t: float                 # simulation time [s]
    ids: list
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    lane: list               # SUMO lane id
    lane_index: np.ndarray   # SUMO lane index (0 = rightmost)

    @property
    def stamp(self) -> float:
        return TIME_BASE + self.t

    @property
    def stamp_parts(self) -> tuple[int, int]:
        """The stamp as exact (sec, nanosec): simulation time is a whole number of milliseconds."""
        ms = int(round(self.t * 1000.0))
        return int(TIME_BASE) + ms // 1000, (ms % 1000) * 1_000_000


class Simulation:
    """One SUMO run through libsumo (one per process at a time); `step()` until it returns None."""

    def __init__(self, folder: str | Path, minutes: float, seed: int, warmup_s: float = 0.0, demand: float = 1.0,
                 road: Road = DEFAULT_ROAD):
        if not (minutes > 0 and math.isfinite(minutes)):
            raise ValueError(f"minutes must be a positive number, got {minutes!r}")
        if warmup_s < 0:
            raise ValueError(f"warmup_s must be >= 0, got {warmup_s!r}")
        self.folder = Path(folder)
        self.minutes = float(minutes)
        self.seed = int(seed)
        self.warmup_s = float(warmup_s)
        self.end_s = round(self.warmup_s + 60.0 * self.minutes, 1)
        self.sumo_dir = self.folder / "sumo"
        self.road = road
        self.net = write_network(self.sumo_dir, road)
        self.routes = write_routes(self.sumo_dir, self.end_s, np.random.default_rng(self.seed), demand, road)
        name = "SUMO highway (driving-intention simulate)" if road == DEFAULT_ROAD else \
            f"SUMO highway (driving-intention simulate: {road.describe()})"
        self.lane_map = lane_map_from_net(self.net, name)
        self._started = False
        self._info: dict[str, VehicleInfo] = {}
        self._segment: dict[str, int] = {}
        self.teleports = 0
        self.collisions: set = set()

    def start(self) -> "Simulation":
        import libsumo
        V = libsumo.constants
        self._vars = (V.VAR_POSITION, V.VAR_ANGLE, V.VAR_SPEED, V.VAR_LANE_ID, V.VAR_LANE_INDEX)
        args = ["sumo", "--net-file", str(self.net), "--route-files", str(self.routes),
                "--begin", "0", "--end", f"{self.end_s:.1f}", "--step-length", f"{DT}", "--seed", str(self.seed),
                "--lateral-resolution", f"{LATERAL_RESOLUTION}", "--xml-validation", "never",
                "--no-step-log", "true", "--duration-log.disable", "true", "--no-warnings", "true",
                "--collision.action", "warn",
                "--collision.check-junctions", "false", "--time-to-teleport", str(TELEPORT_S),
                "--log", str(self.sumo_dir / "sumo.log"), "--threads", "1"]
        try:
            libsumo.start(args)
        except Exception as exc:  # noqa: BLE001 - libsumo raises its own types
            raise SimulationError(f"SUMO did not start: {exc} (see {self.sumo_dir / 'sumo.log'})") from None
        self._libsumo = libsumo
        self._started = True
        return self

    def close(self) -> None:
        if self._started:
            self._started = False
            try:
                self._libsumo.close()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    def step(self) -> Frame | None:
        """Advance 0.1 s; the frame after the step, or None at the end of the simulation."""
        ls = self._libsumo
        sim, veh = ls.simulation, ls.vehicle
        if sim.getTime() >= self.end_s - 1e-6:
            return None
        ls.simulationStep()
        t = round(sim.getTime(), 3)
        self._register_departed()
        self._count_events()
        res = veh.getAllSubscriptionResults()
        P, A, S, L, I = self._vars
        ids, rows, lanes = [], [], []
        for vid, r in res.items():
            lane = r.get(L, "")
            pos = r.get(P)
            if not lane or pos is None or abs(pos[0]) > 1e9:   # teleporting, or not on the road
                continue
            info = self._info.get(vid)
            if info is None:
                continue
            seg = self._segment.get(vid, 0)
            ids.append(vid if seg == 0 else f"{vid}#{seg}")
            rows.append((pos[0], pos[1], r[A], r[S], info.length, info.width, r[I]))
            lanes.append(lane)
        a = np.array(rows, dtype=np.float64).reshape(-1, 7)
        heading = np.radians(90.0 - a[:, 2])
        heading = (heading + math.pi) % (2 * math.pi) - math.pi
        half = a[:, 4] / 2
        return Frame(t, ids, a[:, 0] - half * np.cos(heading), a[:, 1] - half * np.sin(heading), heading,
                     a[:, 3], a[:, 4], a[:, 5], lanes, a[:, 6].astype(np.int64))

    def _register_departed(self) -> None:
        veh = self._libsumo.vehicle
        t = round(self._libsumo.simulation.getTime(), 3)
        for vid in self._libsumo.simulation.getDepartedIDList():
            veh.subscribe(vid, self._vars)
            self._info[vid] = VehicleInfo(vid, veh.getTypeID(vid), veh.getVehicleClass(vid), veh.getRouteID(vid),
                                          t, veh.getLength(vid), veh.getWidth(vid))

    def info(self, vehicle_id: str) -> "VehicleInfo | None":
        """Type, class, route, departure and size of a vehicle (a track id 'v#n' gives v's)."""
        return self._info.get(vehicle_id.split("#", 1)[0])

    def warm_up(self) -> None:
        """Run the warm-up steps (nothing recorded)."""
        while self._started and self._libsumo.simulation.getTime() < self.warmup_s - 1e-6:
            self._libsumo.simulationStep()
            self._register_departed()
            self._count_events()

    def _count_events(self) -> None:
        sim = self._libsumo.simulation
        for vid in sim.getStartingTeleportIDList():
            self.teleports += 1
            self._segment[vid] = self._segment.get(vid, 0) + 1
        for c in sim.getCollisions():
            self.collisions.add((c.collider, c.victim))


class LaneChangeCounter:
    """SUMO's own lane changes: a lane index change on the same normal edge between two steps."""

    def __init__(self):
        self.prev: dict[str, str] = {}
        self.left = 0
        self.right = 0

    def update(self, frame: Frame) -> None:
        for vid, lane, idx in zip(frame.ids, frame.lane, frame.lane_index):
            p = self.prev.get(vid)
            if p is not None and p != lane and not lane.startswith(":") and not p.startswith(":"):
                pe, pi = p.rsplit("_", 1)
                ce, _ = lane.rsplit("_", 1)
                if pe == ce:
                    if int(idx) > int(pi):
                        self.left += 1
                    else:
                        self.right += 1
            self.prev[vid] = lane


# ---------------------------------------------------------------------- the output folder
README = """\
SUMO highway simulation written by `driving-intention simulate` (driving_intention.simulate).

sumo_scene.json   format marker {"format": "driving_intention/sumo", "version": 1} and the run
                  record: seed, minutes, dt, time_base, SUMO version, vehicle and lane-change counts
lanes.yaml        the lane map (format driving_intention/lane_map, frame "map"): one lane per SUMO
                  lane; lane i's left neighbour is lane i+1 of its edge (SUMO lane 0 is rightmost)
trajectories.csv  one row per vehicle per 0.1 s step:
                    t          stamp [s] = simulation time + time_base
                    id         SUMO vehicle id (with #n after the n-th teleport)
                    x, y       centre of the vehicle [m] in the network frame
                    heading    radians, counter-clockwise from +x
                    speed      [m/s]
                    length, width  [m]
                    sumo_lane, sumo_lane_index  SUMO lane id and index (0 = rightmost) of that step
vehicles.csv      one row per vehicle: id, SUMO vType, vehicle class, route, departure time [s of
                  simulation], length, width
sumo/             the generated SUMO input (plain XML network, net, routes) and SUMO's log

Read it with `driving-intention evaluate --data THIS_FOLDER` (datasets/sumo.py).
"""


def _write_rows(f, frame: Frame) -> None:
    stamp = f"{TIME_BASE + frame.t:.3f}"
    f.write("".join(
        f"{stamp},{vid},{x:.3f},{y:.3f},{h:.5f},{v:.3f},{L:.3f},{W:.3f},{lane},{i}\n"
        for vid, x, y, h, v, L, W, lane, i in zip(frame.ids, frame.x.tolist(), frame.y.tolist(),
                                                  frame.heading.tolist(), frame.speed.tolist(),
                                                  frame.length.tolist(), frame.width.tolist(), frame.lane,
                                                  frame.lane_index.tolist())))


def simulate(out_dir: str | Path, minutes: float = 5.0, seed: int = 1, progress: bool = True,
             warmup_s: float = 0.0, demand: float = 1.0, road: Road = DEFAULT_ROAD) -> dict:
    """Run the scenario and write the output folder; returns the sumo_scene.json record."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    sim = Simulation(out, minutes, seed, warmup_s, demand, road)
    sim.lane_map.to_yaml(out / LANES_FILE)
    counter = LaneChangeCounter()
    rows = 0
    seen: set = set()
    steps = int(round(60.0 * sim.minutes / DT))
    tmp = out / (TRAJECTORY_FILE + ".part")
    bar = None
    if progress:
        from .progress import bar as tqdm
        bar = tqdm(total=steps, desc="simulating", unit="step", leave=False)
    try:
        with sim, open(tmp, "w") as f:
            sim.warm_up()
            f.write(",".join(TRAJECTORY_COLUMNS) + "\n")
            while True:
                frame = sim.step()
                if frame is None:
                    break
                counter.update(frame)
                _write_rows(f, frame)
                rows += len(frame.ids)
                seen.update(frame.ids)
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    tmp.replace(out / TRAJECTORY_FILE)
    infos = sorted({sim.info(v).vehicle_id: sim.info(v) for v in seen}.values(), key=lambda i: (i.depart, i.vehicle_id))
    with open(out / VEHICLES_FILE, "w") as f:
        f.write("id,type,vclass,route,depart,length,width\n")
        f.write("".join(f"{i.vehicle_id},{i.type_id},{i.vclass},{i.route},{i.depart:.1f},{i.length:.3f},{i.width:.3f}\n"
                        for i in infos))
    types: dict[str, int] = {}
    for i in infos:
        types[i.type_id] = types.get(i.type_id, 0) + 1
    record = {
        "format": FORMAT, "version": VERSION, "seed": sim.seed, "minutes": sim.minutes, "dt": DT,
        "warmup_s": sim.warmup_s, "time_base": TIME_BASE, "sumo_version": sumo_version(),
        "vehicles": len(infos), "tracks": len(seen), "rows": rows,
        "lane_changes": {"left": counter.left, "right": counter.right},
        "teleports": sim.teleports, "collisions": len(sim.collisions), "vehicle_types": dict(sorted(types.items())),
        "lateral_resolution": LATERAL_RESOLUTION, "road": road.to_dict(),
        "demand_per_hour": {k: v[1] * demand for k, v in road.routes().items()},
        "files": {"trajectories": TRAJECTORY_FILE, "lane_map": LANES_FILE, "vehicles": VEHICLES_FILE},
        "lane_map_digest": sim.lane_map.digest(), "wall_seconds": round(time.time() - t0, 2),
    }
    (out / SCENE_FILE).write_text(json.dumps(record, indent=1) + "\n")
    (out / "README.txt").write_text(README)
    return record


def cmd_simulate(args) -> int:
    out = Path(args.out)
    try:
        road = Road(lanes=int(getattr(args, "lanes", 3)), speed_kmh=float(getattr(args, "speed_kmh", 120.0)),
                    bend_m=float(getattr(args, "bend_m", 18.0)), ramps=not getattr(args, "no_ramps", False),
                    demand=float(getattr(args, "demand", 1.0)))
    except ValueError as exc:
        print(f"driving-intention simulate: error: {exc}", file=sys.stderr)
        return 2
    rec = simulate(out, float(args.minutes), int(args.seed), progress=sys.stderr.isatty(),
                   warmup_s=float(getattr(args, "warmup", 0.0) or 0.0), road=road)
    lc = rec["lane_changes"]
    print(f"simulated {rec['minutes']:g} min of {road.describe()} (seed {rec['seed']}, {rec['sumo_version']}): "
          f"{rec['vehicles']} vehicles, "
          f"{lc['left']} left / {lc['right']} right lane changes, {rec['teleports']} teleports, "
          f"{rec['wall_seconds']:.1f} s")
    print(f"wrote {out}/ ({SCENE_FILE}, {LANES_FILE}, {TRAJECTORY_FILE}, {VEHICLES_FILE})")
    return 0
