"""The node's lane map from topics, over real DDS (loopback, this run's own domain id; the installed predictor
as a subprocess): Autoware's LaneletMapBin on ``vector_map_topic`` replaces the map (logged with its digest and
the publishing node), a broken one is refused and the map in use kept, a node without a map file waits for
one, and a node without map topics subscribes to none. Skipped without autoware_map_msgs or lanelet2."""
from __future__ import annotations

import os
import re
import time
import uuid

import numpy as np
import pytest

from driving_intention.ros import autoware_msgs
from driving_intention.ros.launcher import Predictor
from ros_util import Client, topics

pytestmark = [pytest.mark.ros, pytest.mark.skipif(
    not autoware_msgs.available(),
    reason="Autoware messages not importable (autoware_map_msgs): run `make setup` with ../shared/vendor/autoware_msgs "
           "or AUTOWARE_MSGS_DIR set, or source an Autoware install")]
lanelet2 = pytest.importorskip("lanelet2", reason="the lanelet2 wheel (requirements.txt) is not installed")

BASE = 1_000_000.0
Y_UP = 502.2            # the centre of the far road's left lane (the default US-101 map ends near y = -30)


def far_road_archive(tmp_path) -> bytes:
    """A two-lane road at y = 497 ... 504 m (x 0 ... 800 m), each lane two lanelets, as Lanelet2's boost binary
    archive (what Autoware's map loader publishes in LaneletMapBin.data)."""
    from lanelet2.core import AttributeMap, Lanelet, LaneletMap, LineString3d, Point3d
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector
    ids = iter(range(5000, 6000))

    def line(y, x0, x1, sub):
        return LineString3d(next(ids), [Point3d(next(ids), float(x), y, 0.0) for x in np.linspace(x0, x1, 9)],
                            AttributeMap({"type": "line_thin", "subtype": sub}))
    lmap = LaneletMap()
    attrs = {"type": "lanelet", "subtype": "road", "location": "urban", "one_way": "yes"}
    for x0, x1 in ((0.0, 300.0), (300.0, 800.0)):
        top, mid, low = line(504.0, x0, x1, "solid"), line(500.5, x0, x1, "dashed"), line(497.0, x0, x1, "solid")
        lmap.add(Lanelet(next(ids), top, mid, AttributeMap(attrs)))
        lmap.add(Lanelet(next(ids), mid, low, AttributeMap(attrs)))
    path = tmp_path / "far_road.bin"
    lanelet2.io.write(str(path), lmap, UtmProjector(Origin(35.6, 139.7)))
    return path.read_bytes()


def vector_map(data: bytes, frame: str = "map", name: str = "far road"):
    aw = autoware_msgs.require()
    msg = aw.LaneletMapBin()
    msg.header.frame_id = frame
    msg.name_map = name
    msg.version_map = "1"
    msg.data = data
    return msg


class MapLoader:
    """A node named like Autoware's map loader that publishes latched LaneletMapBin messages."""

    def __init__(self, topic: str):
        import rclpy
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        self.name = "test_map_loader_" + uuid.uuid4().hex[:6]
        self.node = rclpy.create_node(self.name)
        latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             history=HistoryPolicy.KEEP_LAST, depth=1)
        self.pub = self.node.create_publisher(autoware_msgs.require().LaneletMapBin, topic, latched)

    def publish(self, msg):
        self.pub.publish(msg)

    def close(self):
        self.node.destroy_node()


def send(c: Client, s: float):
    from driving_intention.ros.convert import make_tracked_array
    c.publish(make_tracked_array(BASE + s, "map", ["a"], [10 + 20 * s], [Y_UP], [0.0], [20.0], [4.5], [1.8]),
              spin=0.01)


def wait_log(node, text: str, c: Client, timeout: float = 30.0) -> str:
    deadline = time.time() + timeout
    while text not in node.log() and time.time() < deadline:
        c.spin(0.05)
    assert text in node.log(), node.log()[-3000:]
    return node.log()


def lines_with(log: str, text: str) -> list:
    return [ln for ln in log.splitlines() if text in ln]


def test_a_vector_map_replaces_the_map_and_a_broken_one_is_refused(ros, tmp_path):
    from driving_intention.maps.autoware import read_lanelet_map_bin
    t = topics()
    t["vector_map_topic"] = t["input_topic"] + "_vector_map"
    data = far_road_archive(tmp_path)
    expected = read_lanelet_map_bin(data, name="vector map far road", frame_id="map")
    with Predictor({**t, "input_qos": "reliable"}) as node:
        node.wait_ready()
        assert f"replaced by vector maps on {t['vector_map_topic']}" in node.log()
        c = Client(t)
        c.wait_matched()
        k = 0
        send(c, 0.0)
        c.wait_answers(1)
        assert c.answers[0].intentions[0].status == 2            # off the bundled US-101 map
        loader = MapLoader(t["vector_map_topic"])
        loader.publish(vector_map(data))
        log = wait_log(node, "lane map replaced by", c)
        (line,) = lines_with(log, "lane map replaced by")
        assert f"'vector map far road' ({len(expected.lanes)} lanes, frame 'map', digest {expected.digest()})" in line
        assert f"from {t['vector_map_topic']}, published by node /{loader.name}" in line
        assert "all windows restarted (it replaces '" in line
        for k in range(1, 50):
            send(c, k * 0.1)
        c.wait_answers(50)
        last = c.answers[-1].intentions[0]
        left_lane = {ln.lane_id for ln in expected.lanes if ln.left[0][1] > 503}         # the lanelets at y 500.5-504
        assert last.status == 0 and last.lane_id in left_lane, (last.status, last.status_reason, last.lane_id)
        # a broken archive, then an empty one: refused one by one, the far road kept, answers go on
        n_before = len(c.answers)
        loader.publish(vector_map(os.urandom(4096), name="garbage"))
        log = wait_log(node, "bad lane map message on", c)
        loader.publish(vector_map(b"", name="empty"))
        deadline = time.time() + 20
        while len(lines_with(node.log(), "bad lane map message on")) < 2 and time.time() < deadline:
            c.spin(0.05)
        refused = lines_with(node.log(), "bad lane map message on")
        assert len(refused) == 2, node.log()[-3000:]
        assert "not a Lanelet2 map archive" in refused[0] and "holds no data" in refused[1]
        for ln in refused:
            assert f"{t['vector_map_topic']} (vector map) from node /{loader.name}, refused" in ln and "WARN" in ln
            assert f"the map in use, 'vector map far road' (digest {expected.digest()}), is kept" in ln
        # a map in another frame: refused too
        loader.publish(vector_map(data, frame="earth"))
        wait_log(node, "lane map in another frame on", c)
        assert "its frame 'earth' is not frame_id 'map'" in node.log()
        for k in range(50, 80):
            send(c, k * 0.1)
        c.wait_answers(n_before + 30)
        c.spin(1.2)
        assert all(a.intentions[0].status == 0 for a in c.answers[-10:])
        assert len(lines_with(node.log(), "lane map replaced by")) == 1
        vals = dict((kv.key, kv.value) for kv in c.diags[-1].status[0].values)
        assert vals["rejected: bad lane map message"] == "2" and vals["rejected: lane map in another frame"] == "1"
        assert "Traceback" not in node.log()
        print("\n".join(ln for ln in node.log().splitlines() if "lane map" in ln))
        loader.close()
        c.close()


def test_without_a_map_file_the_node_answers_off_the_map_until_the_vector_map_arrives(ros, tmp_path):
    t = topics()
    t["vector_map_topic"] = t["input_topic"] + "_vector_map"
    data = far_road_archive(tmp_path)
    with Predictor({**t, "input_qos": "reliable", "lane_map_file": "", "executor": "events"}) as node:
        node.wait_ready()
        log = node.log()
        assert f"lane map: none yet (waiting for vector maps on {t['vector_map_topic']})" in log
        c = Client(t)
        c.wait_matched()
        for k in range(12):
            send(c, k * 0.1)
        c.wait_answers(12)
        for a in c.answers:
            v = a.intentions[0]
            assert v.status == 2 and v.status_reason.startswith("no lane map yet (waiting for one on"), v.status_reason
        wait_log(node, "answered STATUS_OFF_MAP: no lane map yet", c)
        loader = MapLoader(t["vector_map_topic"])
        loader.publish(vector_map(b"\x00" * 64, name="garbage"))         # refused: still no map
        log = wait_log(node, "bad lane map message on", c)
        assert "still no lane map: every vehicle is answered STATUS_OFF_MAP" in log
        loader.publish(vector_map(data))
        log = wait_log(node, "lane map replaced by", c)
        assert "the first lane map: vehicles are predicted from now on" in log
        assert f"published by node /{loader.name}" in log
        for k in range(12, 70):
            send(c, k * 0.1)
        c.wait_answers(70)
        assert c.answers[-1].intentions[0].status == 0, c.answers[-1].intentions[0].status_reason
        print("\n".join(ln for ln in node.log().splitlines() if "lane map" in ln))
        loader.close()
        c.close()


def test_without_map_topics_the_node_subscribes_to_no_map(ros, tmp_path):
    """The defaults: no vector_map_topic, lane_map_topic "" -- a LaneletMapBin on /map/vector_map and a lane map on
    /lane_map (the old default topic) are not received; the node has no subscription on either."""
    import json

    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from driving_intention.lanes import Lane, LaneMap
    t = topics()
    with Predictor({**t, "input_qos": "reliable"}) as node:
        node.wait_ready()
        assert "replaced by" not in [ln for ln in node.log().splitlines() if "predictor ready" in ln][0]
        c = Client(t)
        c.wait_matched()
        loader = MapLoader("/map/vector_map")
        loader.publish(vector_map(far_road_archive(tmp_path)))
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        text_pub = c.node.create_publisher(String, "/lane_map", latched)
        far = LaneMap([Lane("up", [[0, 504], [800, 504]], [[0, 500.5], [800, 500.5]])], name="far road")
        text_pub.publish(String(data=json.dumps(far.to_dict())))
        for k in range(30):
            send(c, k * 0.1)
            c.spin(0.02)
        c.wait_answers(30)
        c.spin(1.0)
        assert all(a.intentions[0].status == 2 for a in c.answers)        # still the bundled map: off it
        assert "lane map replaced" not in node.log() and "bad lane map message" not in node.log()
        node_names = set()
        for topic in ("/map/vector_map", "/lane_map"):
            subs = c.node.get_subscriptions_info_by_topic(topic)
            node_names |= {i.node_name for i in subs}
        assert "driving_intention_predictor" not in node_names, node_names
        # the predictor is on the graph (its input subscription), so the check above means something
        assert "driving_intention_predictor" in {i.node_name for i in c.node.get_subscriptions_info_by_topic(
            t["input_topic"])}
        assert re.search(r"lane map '[^']+' \(\d+ lanes, frame 'map'\); input", node.log())
        loader.close()
        c.close()


@pytest.mark.parametrize("params, msg", [
    ({"lane_map_file": ""}, "parameter lane_map_file is empty and neither vector_map_topic nor lane_map_topic is set"),
    ({"lane_map_file": "", "vector_map_topic": "bad topic name!"}, "parameter vector_map_topic = 'bad topic name!'"),
])
def test_start_up_without_any_map_source_fails_clearly(ros, params, msg):
    import subprocess
    p = Predictor({**topics(), **params})
    p.start()
    try:
        rc = p.proc.wait(30)
    except subprocess.TimeoutExpired:
        p.stop()
        rc = None
    log = p.log()
    assert rc == 2, log
    assert "start-up failed" in log and msg in log and "Traceback" not in log
