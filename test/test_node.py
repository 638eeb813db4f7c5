"""The installed predictor executable over real DDS (loopback, this run's own domain id)."""
from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pytest
import yaml

from driving_intention.ros.launcher import REPO, Predictor, predictor_executable
from ros_util import Client, by_id, odometry, probs, run_to_exit, topics

pytestmark = pytest.mark.ros
BASE = 1_000_000.0    # stamps well away from zero (a zero stamp is rejected)


def lane_y(lane):      # centre of NGSIM lane `lane` (1 = leftmost) in the map frame
    return -(lane - 0.5) * 3.6576


def arrays_for(vehicles, t):
    """vehicles: {id: (t_start, t_end, x0, lane, speed)} -> the TrackedVehicleArray fields at t."""
    ids, x, y, h, v = [], [], [], [], []
    for vid, (a, b, x0, lane, sp) in vehicles.items():
        if a - 1e-9 <= t <= b + 1e-9:
            ids.append(vid); x.append(x0 + sp * (t - a)); y.append(lane_y(lane)); h.append(0.0); v.append(sp)
    n = len(ids)
    return ids, np.array(x), np.array(y), np.array(h), np.array(v), np.full(n, 4.5), np.full(n, 1.8)


def test_answers_status_and_staleness(ros):
    from driving_intention.ros.convert import make_tracked_array
    t = topics()
    vehicles = {"A": (0, 12, 10, 2, 15), "B": (0, 4.9, 40, 3, 14), "C": (3, 12, 70, 4, 13), "B2": (0, 0, 0, 0, 0)}
    vehicles.pop("B2")
    with Predictor({**t, "input_qos": "reliable", "stale_s": 2.0}) as node:
        node.wait_ready()
        c = Client(t)
        c.wait_matched()
        stamps = np.round(np.arange(0, 12.01, 0.1), 1)
        schedule = dict(vehicles)
        for s in stamps:
            if s >= 8.0:
                schedule["B"] = (8.0, 12, 120, 3, 14)      # B comes back after 3 s away
            c.publish(make_tracked_array(BASE + s, "map", *arrays_for(schedule, s)), spin=0.005)
        ans = c.wait_answers(len(stamps))
        assert len(ans) == len(stamps), node.log()[-2000:]
        got = {round(a.header.stamp.sec + a.header.stamp.nanosec * 1e-9 - BASE, 1): by_id(a) for a in ans}
        ok = 0
        for s, vs in got.items():
            for v in vs.values():
                if v.status == 0:
                    ok += 1
                    assert probs(v).sum() == pytest.approx(1.0, abs=1e-6)
                    assert v.intention == int(np.argmax(probs(v))) and v.steps_observed + v.steps_interpolated == 9
                    assert v.lane_id in {"2", "3", "4"}
                else:
                    assert np.all(np.isnan(probs(v))) and v.intention == 255 and v.status_reason
        assert ok > 100
        assert got[2.0]["A"].status == 1 and got[2.0]["A"].steps_observed == 5      # not yet: 2 s of history
        assert got[4.0]["A"].status == 0                                             # 9 steps at 0, 0.5, ..., 4
        assert got[5.0]["C"].status == 1 and "5 of 9" in got[5.0]["C"].status_reason
        assert got[7.0]["C"].status == 0
        assert "B" not in got[6.0]                                                   # not in the input
        # B was unseen for 3 s > stale_s: its window restarted when it came back
        assert got[8.5]["B"].status == 1 and got[8.5]["B"].steps_observed == 2
        assert got[12.0]["B"].status == 0
        c.spin(1.0)
        tracked = [int(dict((kv.key, kv.value) for kv in d.status[0].values)["tracked_vehicles"]) for d in c.diags]
        assert 2 in tracked and 3 in tracked                    # B evicted while away, back later
        c.close()


def test_node_equals_offline_scorer_on_a_recorded_scene(ros, commonroad_dir, tmp_path):
    """Probabilities published for a real NGSIM scene equal the offline scorer's on the same windows."""
    from driving_intention.datasets.commonroad import read_scene
    from driving_intention.models import Scorer, save_model
    from driving_intention.models.train import TrainSettings, train
    from driving_intention.ros.convert import make_tracked_array
    from driving_intention.samples import build_samples
    from driving_intention.datasets import load_folder
    from driving_intention.windows import scene_series

    scenes = load_folder(commonroad_dir).scenes
    # the full decision path: surrounding features, HMM bands, logistic decision, topology mask
    settings = TrainSettings(kind="continuous", feature_set="target+surround+speed.v2", states=3, mixtures=1,
                             n_iter=5, n_jobs=1, bands=[[0.0, 0.5, 1.0], [1.5, 2.0, 2.5, 3.0]],
                             min_band_windows=4, decision="logistic", topology_mask=True)
    model = train(build_samples(scenes[:20], settings.feature_set), settings)
    assert model.n_components > 3 and model.decision["type"] == "logistic"
    model_path = save_model(model, tmp_path / "m.npz")
    scene = max(scenes[20:], key=lambda s: len(s.tracks) * s.duration)
    map_path = tmp_path / "lanes.yaml"
    scene.lane_map.to_yaml(map_path)
    t = topics()
    with Predictor({**t, "input_qos": "reliable", "model_file": str(model_path),
                    "lane_map_file": str(map_path)}) as node:
        node.wait_ready()
        c = Client(t)
        c.wait_matched()
        times = sorted({round(float(x), 6) for tr in scene.tracks for x in tr.t})
        for s in times:
            ids, rows = [], []
            for tr in scene.tracks:
                i = np.flatnonzero(np.abs(tr.t - s) < 1e-6)
                if i.size:
                    j = i[0]
                    ids.append(tr.vehicle_id)
                    rows.append((tr.x[j], tr.y[j], tr.heading[j], tr.speed[j], tr.length, tr.width))
            a = np.array(rows)
            c.publish(make_tracked_array(BASE + s, "map", ids, *a.T), spin=0.002)
        ans = c.wait_answers(len(times), timeout=60)
        assert len(ans) == len(times)
        c.close()
    got = {}
    for a in ans:
        s = a.header.stamp.sec + a.header.stamp.nanosec * 1e-9 - BASE
        for v in a.intentions:
            got[(v.id, round(s, 3))] = v
    from driving_intention.lanes import LaneMap
    scene.lane_map = LaneMap.load(map_path)
    sc = Scorer(model)
    compared = 0
    lm = scene.lane_map
    for ser in scene_series(scene, settings.feature_set):
        for e in range(8, len(ser.k)):
            if ser.k[e] - ser.k[e - 8] != 8 or np.any(ser.lane[e - 8:e + 1] < 0):
                continue
            la, lf = ser.lane[e], ser.lane[e - 8]
            res = sc.score(ser.rows[None, e - 8:e + 1], has_left=[lm.has_left[la] | lm.has_left[lf]],
                           has_right=[lm.has_right[la] | lm.has_right[lf]])
            v = got[(ser.vehicle_id, round(float(ser.k[e] * 0.5), 3))]
            assert v.status == 0
            np.testing.assert_allclose([v.log_likelihood_left, v.log_likelihood_right, v.log_likelihood_keep],
                                       res.loglik[0], rtol=0, atol=1e-6)
            np.testing.assert_allclose(probs(v), res.prob[0], atol=1e-6)
            compared += 1
    assert compared > 50


def test_odometry_input(ros):
    t = topics()
    with Predictor({**t, "input_type": "odometry", "input_qos": "reliable"}) as node:
        node.wait_ready()
        c = Client(t, input_type="odometry")
        c.wait_matched()
        stamps = np.round(np.arange(0, 6.01, 0.1), 1)
        for s in stamps:
            for vid, x0, lane in (("car1", 10.0, 2), ("car2", 30.0, 3)):
                c.publish(odometry(vid, BASE + s, x0 + 12.0 * s, lane))
            c.spin(0.005)
        ans = c.wait_answers(len(stamps))
        assert len(ans) >= len(stamps) - 1
        last = by_id(ans[-1])
        assert set(last) == {"car1", "car2"}
        for v in last.values():
            assert v.status == 0 and probs(v).sum() == pytest.approx(1, abs=1e-6)
        c.close()


def _run_node(params: dict, timeout=30):
    return run_to_exit(Predictor(params), timeout)


@pytest.mark.parametrize("params, msg", [
    ({"model_file": "/nonexistent/model.npz"}, "cannot load the model: model file not found"),
    ({"lane_map_file": "/nonexistent/lanes.yaml"}, "cannot load the lane map: lane map file not found"),
    ({"input_type": "radar"}, "input_type must be one of"),
    ({"min_covered_steps": 12}, "min_covered_steps (12) cannot exceed window_steps"),
    ({"grid_s": 0.3}, "grid_s (0.3) must divide step_s"),
    ({"reorder_allowance_s": 2.0}, "reorder_allowance_s (2.0) must be below reset_backward_s"),
    ({"output_rate_hz": 0.0}, "output_rate_hz must be in [0.1, 100]"),
    ({"stale_s": -1.0}, "stale_s must be a non-negative number"),
    ({"input_qos": "fast"}, "input_qos must be sensor_data or reliable"),
    ({"frame_id": "odom"}, "differs from the lane map's frame"),
    ({"log_prior": [1.0, 2.0]}, "log_prior must be a list of 3 numbers"),
    ({"step_s": 1.0}, "trained on window_steps = 9 of step_s = 0.5"),
    ({"cpu_affinity": "one"}, "parameter cpu_affinity: 'one' is not a core list"),
    ({"cpu_affinity": "4000"}, "parameter cpu_affinity: '4000': core(s) [4000] are not among this process's cores"),
])
def test_bad_start_up_fails_with_a_clear_message(ros, params, msg):
    rc, log = _run_node({**topics(), **params})
    assert rc == 2, log
    assert "start-up failed" in log and msg in log and "Traceback" not in log


def test_broken_model_file_fails_start_up(ros, tmp_path):
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04 truncated")
    rc, log = _run_node({**topics(), "model_file": str(tmp_path / "bad.npz")})
    assert rc == 2 and "truncated or corrupt" in log


def test_sigterm_shuts_down_cleanly(ros):
    p = Predictor(topics())
    p.start()
    p.wait_ready()
    rc = p.stop(sig=signal.SIGTERM)
    assert rc == 0, p.log()
    assert "shutting down" in p.log() and "Traceback" not in p.log()


def test_install_layout_for_ros2_run():
    exe = predictor_executable()
    assert exe == REPO / "install/driving_intention/lib/driving_intention/predictor"
    assert (REPO / "install/driving_intention/share/ament_index/resource_index/packages/driving_intention").exists()
    share = REPO / "install/driving_intention/share/driving_intention"
    for f in ("package.xml", "config/predictor.yaml", "config/models/default.npz", "launch/predictor.launch.py",
              "config/lanes/us101_ngsim_12ft.yaml"):
        assert (share / f).exists(), f


def test_predictor_yaml_matches_the_declared_defaults():
    from driving_intention.ros.node import PARAMETERS
    d = yaml.safe_load((REPO / "config/predictor.yaml").read_text())["/**"]["ros__parameters"]
    assert d == {k: v for k, (v, _) in PARAMETERS.items()}


def test_lane_map_from_a_latched_topic(ros):
    """A lane map published on the latched topic replaces the file's map."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    from driving_intention.lanes import Lane, LaneMap
    from driving_intention.ros.convert import make_tracked_array
    t = topics()
    t["lane_map_topic"] = t["input_topic"] + "_map"
    # a two-lane road far away from the default map (y around +500 m)
    m = LaneMap([Lane("up", [[0, 504], [800, 504]], [[0, 500.5], [800, 500.5]], right_neighbour="down"),
                 Lane("down", [[0, 500.5], [800, 500.5]], [[0, 497], [800, 497]], left_neighbour="up")],
                name="far road")
    with Predictor({**t, "input_qos": "reliable"}) as node:
        node.wait_ready()
        c = Client(t)
        c.wait_matched()
        send = lambda s: c.publish(make_tracked_array(BASE + s, "map", ["a"], [10 + 20 * s], [502.2], [0], [20],  # noqa: E731
                                                      [4.5], [1.8]), spin=0.01)
        send(0.0)
        c.wait_answers(1)
        assert c.answers[0].intentions[0].status == 2            # off the default map
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        pub = c.node.create_publisher(String, t["lane_map_topic"], latched)
        import json
        pub.publish(String(data=json.dumps(m.to_dict())))
        deadline = __import__("time").time() + 10
        while "lane map replaced" not in node.log() and __import__("time").time() < deadline:
            c.spin(0.05)
        assert "lane map replaced by 'far road'" in node.log()
        for k in range(1, 50):
            send(k * 0.1)
        c.wait_answers(50)
        last = c.answers[-1].intentions[0]
        assert last.status == 0 and last.lane_id == "up"
        c.close()


def test_readme_parameter_table_is_the_declared_parameters():
    """README's parameter table lists every parameter with the code's default and description."""
    import json
    import re
    from driving_intention.ros.parameters import PARAMETERS, READ_ONLY
    text = (REPO / "README.md").read_text()
    section = text.split("### Parameters", 1)[1].split("\n### ", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\| `(\w+)` \| `(.*)` \| (live|read-only) \| (.*) \|$", line)
        if m:
            rows[m.group(1)] = (m.group(2), m.group(3), m.group(4))
    assert set(rows) == set(PARAMETERS)
    for name, (default, desc) in PARAMETERS.items():
        assert rows[name] == (json.dumps(default), "read-only" if name in READ_ONLY else "live", desc), name


@pytest.mark.parametrize("speed,expect", [(12.0, False), (50.0, True)])
def test_diagnostics_and_a_warning_when_the_input_leaves_the_training_ranges(ros, speed, expect):
    """The default model (trained on US-101 and simulated roads up to motorway speeds) on traffic at
    50 m/s: the diagnostics report the share of answers with v above its training range, level WARN,
    and one warning names v; at 12 m/s nothing is out of range."""
    from driving_intention.ros.convert import make_tracked_array
    t = topics()
    vehicles = {f"v{i}": (0, 14, 25.0 * i, 2 + i % 3, speed) for i in range(8)}
    with Predictor({**t, "input_qos": "reliable", "ood_window_s": 5.0}) as node:
        node.wait_ready()
        assert "model inputs: trained on ngsim_us101_vehicles, ngsim_us101_commonroad, corpus_train" in node.log()
        c = Client(t)
        c.wait_matched()
        stamps = np.round(np.arange(0, 14.01, 0.1), 1)
        for s in stamps:
            c.publish(make_tracked_array(BASE + s, "map", *arrays_for(vehicles, s)), spin=0.004)
        assert len(c.wait_answers(len(stamps))) == len(stamps), node.log()[-2000:]
        c.spin(1.0)
        last = dict((kv.key, kv.value) for kv in c.diags[-1].status[0].values)
        level = c.diags[-1].status[0].level
        level = level if isinstance(level, int) else ord(level)      # a byte field
        assert int(last["inputs_outside_training_answers"]) >= 50
        share_v = float(last["outside_training: v"])
        # the answers the decision gave without v (its fallback): all of them at 50 m/s, none at 12
        assert int(last["decided_without: v"]) == (int(last["predictions"]) if expect else 0)
        if expect:
            assert share_v == 1.0 and float(last["inputs_outside_training_share"]) == 1.0
            assert level == 1 and "v above" in c.diags[-1].status[0].message
            lines = [ln for ln in node.log().splitlines() if "training range" in ln]
            assert len(lines) == 1 and "v above the model's training range" in lines[0] and "WARN" in lines[0]
        else:
            assert share_v == 0.0 and float(last["inputs_outside_training_share"]) < 0.2 and level == 0
            assert "training range" not in node.log()
        c.close()


@pytest.mark.parametrize("model_file,drift_m,warn", [("models/default.npz", 0.0, False),
                                                     ("models/default.npz", 1.0, True),
                                                     ("models/v2x.npz", 1.0, False),
                                                     ("models/v2x.npz", 2.5, True)])
def test_diagnostics_report_the_feeds_position_error_against_the_models_training(ros, model_file, drift_m, warn):
    """The messages report a drifting position error in their pose covariance (a GNSS-based V2X feed): the
    diagnostics give the feed's white / drifting error and the model's trained 99th percentiles; a reported metre
    of drift is beyond anything the default saw (one warning, which names the V2X model), within the V2X model's
    levels (up to 1.5 m), and 2.5 m beyond those too."""
    from driving_intention.ros.convert import make_tracked_array
    t = topics()
    rng = np.random.default_rng(5)
    vehicles = {f"v{i}": (0, 14, 25.0 * i, 2 + i % 3, 14.0) for i in range(8)}
    offset = {vid: rng.normal(0.0, drift_m, 2) for vid in vehicles}      # drifting error: slow, here constant
    with Predictor({**t, "input_qos": "reliable", "model_file": model_file, "diagnostics_period_s": 1.0}) as node:
        node.wait_ready()
        c = Client(t)
        c.wait_matched()
        stamps = np.round(np.arange(0, 14.01, 0.1), 1)
        for s in stamps:
            ids, x, y, h, v, ln, wd = arrays_for(vehicles, s)
            dx = np.array([offset[i][0] for i in ids])
            dy = np.array([offset[i][1] for i in ids])
            msg = make_tracked_array(BASE + s, "map", ids, x + dx, y + dy, h, v, ln, wd)
            for tv in msg.vehicles:
                cov = [0.0] * 36
                cov[0] = cov[7] = drift_m ** 2
                cov[35] = np.radians(1.0) ** 2
                tv.pose.covariance = cov
            c.publish(msg, spin=0.004)
        assert len(c.wait_answers(len(stamps))) == len(stamps), node.log()[-2000:]
        c.spin(1.0)
        last = dict((kv.key, kv.value) for kv in c.diags[-1].status[0].values)
        assert float(last["position_error_drift_m"]) == pytest.approx(drift_m, abs=0.05)
        assert float(last["position_error_white_m"]) < 0.05
        from driving_intention.models import load_model
        from driving_intention.paths import resolve
        recorded = load_model(resolve(model_file)).meta["noise"]
        assert float(last["position_error_drift_trained_m"]) == pytest.approx(recorded["drift"][1], abs=1e-3)
        assert float(last["position_error_white_trained_m"]) == pytest.approx(recorded["white"][1], abs=1e-3)
        share = float(last["position_error_drift_beyond_training_share"])
        lines = [ln for ln in node.log().splitlines() if "noisier than anything the model" in ln]
        if warn:
            assert share == 1.0 and len(lines) == 1 and "models/v2x.npz" in lines[0] and "WARN" in lines[0]
        else:
            assert share == 0.0 and not lines
        c.close()
