"""Measurement errors in the feeds of `driving-intention bag` / `feeds` (ros/bag.py `Feed.error`, an
estimation.error_model.ErrorModel): on real NGSIM tracks the positions, headings and speeds read back from a
noisy bag differ from the clean bag's by the set error (white: independent; drift: Gauss-Markov with the
set correlation time), the messages' covariances report it (or stay zero), the timing of the feed is that
of the same feed without errors, the ground truth scores the original samples, and bad settings are refused
with a one-line message. No ROS runtime needed (rosbags only)."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from driving_intention import cli
from driving_intention.datasets import load_folder
from driving_intention.datasets.rosbag import NS, ODOMETRY_TOPIC, ground_truth_samples, read_bag
from driving_intention.estimation.error_model import ErrorModel
from driving_intention.feeds import GROUPS, NOISE_VARIANTS, VARIANTS, FeedsError, parse_feeds, parse_variant
from driving_intention.ros.bag import BagWriteError, Feed, write_bag
from driving_intention.samples import build_samples
from test_bag import copy_vehicles, raw_messages

N_VEHICLES = 8                       # ~45 s of 10 Hz NGSIM observations each


@pytest.fixture(scope="module")
def ngsim(vehicles_dir, tmp_path_factory):
    """A few real NGSIM US-101 vehicles (one-vehicle scenes on one absolute clock) and their clean bag."""
    root = tmp_path_factory.mktemp("ngsim")
    src = copy_vehicles(vehicles_dir, root / "src", n=N_VEHICLES)
    scenes = load_folder(src).scenes
    assert len(scenes) == N_VEHICLES
    clean = root / "clean"
    write_bag(scenes, clean)
    return scenes, clean, root


def mcap(bag) -> bytes:
    """The bytes of a bag's storage file (named after its folder)."""
    return (bag / f"{bag.name}.mcap").read_bytes()


def messages(bag, topic="/tracked_vehicles"):
    """[(record ns, stamp ns, [vehicle dicts])] of the input topic, in record order."""
    from rosbags.highlevel import AnyReader
    out = []
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        for c, log_ns, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype)
            st = m.header.stamp.sec * NS + m.header.stamp.nanosec
            items = [(m.child_frame_id, m.pose, m.twist)] if topic == ODOMETRY_TOPIC else \
                [(v.id, v.pose, v.twist) for v in m.vehicles]
            vs = []
            for vid, pose, twist in items:
                q = pose.pose.orientation
                vs.append({"id": vid, "x": pose.pose.position.x, "y": pose.pose.position.y,
                           "yaw": math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y ** 2 + q.z ** 2)),
                           "speed": twist.twist.linear.x, "pose_cov": np.array(pose.covariance),
                           "twist_cov": np.array(twist.covariance)})
            out.append((log_ns, st, vs))
    return out


def by_vehicle(msgs) -> dict:
    """{id: {stamp: vehicle dict}}"""
    out: dict = {}
    for _, st, vs in msgs:
        for v in vs:
            out.setdefault(v["id"], {})[st] = v
    return out


def errors(noisy, clean) -> dict:
    """{id: (stamps [s], dx, dy, dyaw, dspeed, clean speed)} at the stamps both bags hold (all of them)."""
    a, b = by_vehicle(noisy), by_vehicle(clean)
    assert a.keys() == b.keys()
    out = {}
    for vid in a:
        assert a[vid].keys() == b[vid].keys(), vid          # the same messages, only the values differ
        st = sorted(a[vid])
        get = lambda d, k: np.array([d[vid][s][k] for s in st])  # noqa: E731
        dyaw = np.angle(np.exp(1j * (get(a, "yaw") - get(b, "yaw"))))
        out[vid] = (np.array(st) / NS, get(a, "x") - get(b, "x"), get(a, "y") - get(b, "y"), dyaw,
                    get(a, "speed") - get(b, "speed"), get(b, "speed"))
    return out


def pooled(err: dict, k: int) -> np.ndarray:
    return np.concatenate([e[k] for e in err.values()])


def lag1(err: dict, k: int) -> tuple[float, float]:
    """(pooled lag-1 autocorrelation of error k within each vehicle, mean exp(-dt) factor's dt)."""
    num = den = 0.0
    dts = []
    for e in err.values():
        v = e[k]
        num += float(np.sum(v[1:] * v[:-1]))
        den += float(np.sum(v[:-1] ** 2))
        dts.append(np.diff(e[0]))
    return num / den, np.concatenate(dts)


def assert_covariances(msgs, pose_pos: float, pose_yaw: float, twist_speed: float):
    for _, _, vs in msgs:
        for v in vs:
            want = np.zeros(36)
            want[0] = want[7] = pose_pos
            want[35] = pose_yaw
            np.testing.assert_array_equal(v["pose_cov"], want)
            want = np.zeros(36)
            want[0] = twist_speed
            np.testing.assert_array_equal(v["twist_cov"], want)


# ---------------------------------------------------------------------- statistics on real tracks
def test_white_error_has_the_set_spread_and_is_reported_in_the_covariances(ngsim):
    scenes, clean, root = ngsim
    model = ErrorModel(white_m=0.3, heading_deg=2.0, speed_mps=0.5)
    bag = root / "white"
    write_bag(scenes, bag, feed=Feed(error=model, seed=3))
    noisy, ref = messages(bag), messages(clean)
    assert [(t, s) for t, s, _ in noisy] == [(t, s) for t, s, _ in ref]      # the data's own times, all kept
    err = errors(noisy, ref)
    for k in (1, 2):                                                         # x, y
        d = pooled(err, k)
        assert d.size > 2500
        assert abs(d.std() / 0.3 - 1) < 0.10 and abs(d.mean()) < 4 * 0.3 / math.sqrt(d.size)
        assert abs(lag1(err, k)[0]) < 0.1                                     # white: no memory
    d = pooled(err, 3)
    assert abs(d.std() / math.radians(2.0) - 1) < 0.10
    fast = pooled(err, 5) > 2.5                                              # away from the clip at 0 m/s
    assert abs(pooled(err, 4)[fast].std() / 0.5 - 1) < 0.10
    assert_covariances(noisy, 0.3 ** 2, math.radians(2.0) ** 2, 0.5 ** 2)
    assert_covariances(ref, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("tau", [2.0, 20.0])
def test_drift_error_is_gauss_markov_with_the_set_std_and_correlation_time(ngsim, tau):
    scenes, clean, root = ngsim
    bag = root / f"drift{tau:g}"
    write_bag(scenes, bag, feed=Feed(error=ErrorModel(drift_m=1.0, drift_tau_s=tau), seed=5))
    noisy = messages(bag)
    err = errors(noisy, messages(clean))
    for k in (1, 2):
        rho, dt = lag1(err, k)
        assert np.allclose(dt, 0.1, atol=1e-6)                               # NGSIM: 10 Hz
        assert rho == pytest.approx(math.exp(-0.1 / tau), abs=0.02 if tau < 10 else 0.005)
        innov = []                                                           # e_k - a e_{k-1} = b w_k
        a = math.exp(-0.1 / tau)
        for e in err.values():
            innov.append((e[k][1:] - a * e[k][:-1]) / (1.0 * math.sqrt(1 - a * a)))
        innov = np.concatenate(innov)
        assert abs(innov.std() - 1) < 0.1 and abs(np.corrcoef(innov[1:], innov[:-1])[0, 1]) < 0.1
        if tau < 10:      # 45 s tracks hold ~10 correlation times: the error's own spread is seen
            assert abs(np.sqrt(np.mean(pooled(err, k) ** 2)) - 1.0) < 0.2
    assert np.abs(pooled(err, 3)).max() < 1e-12 and np.all(pooled(err, 4) == 0)    # positions only
    assert_covariances(noisy, 1.0, 0.0, 0.0)


def test_without_covariance_the_messages_carry_zeros_and_the_cli_writes_the_same_bag(ngsim, capsys):
    scenes, clean, root = ngsim
    src = root / "src"
    bag = root / "nocov_api"
    feed = Feed(error=ErrorModel(white_m=0.3, heading_deg=1.0, covariance=False), seed=2)
    write_bag(scenes, bag, feed=feed, source={"path": str(src), "kind": load_folder(src).kind, "lane_map_file": ""})
    noisy = messages(bag)
    err = errors(noisy, messages(clean))
    assert abs(pooled(err, 1).std() / 0.3 - 1) < 0.1
    assert_covariances(noisy, 0.0, 0.0, 0.0)
    gt = json.loads((bag / "ground_truth.json").read_text())
    assert gt["feed"]["error"] == feed.error.to_dict() and "covariance zero" in gt["feed"]["description"]
    assert "| covariances | all zero |" in (bag / "README.md").read_text()
    # the same through the command line
    out = root / "nocov_cli"
    assert cli.main(["bag", "--data", str(src), "--out", str(out), "--white-m", "0.3", "--heading-deg", "1",
                     "--no-covariance", "--seed", "2"]) == 0
    assert "white 0.3 m" in capsys.readouterr().out
    assert raw_messages(out, "/tracked_vehicles") == raw_messages(bag, "/tracked_vehicles")


def test_same_seed_same_bytes_and_a_clean_error_model_is_the_exact_bag(ngsim):
    scenes, clean, root = ngsim
    feed = Feed(error=ErrorModel(white_m=0.2, drift_m=1.0, heading_deg=1.0, speed_mps=0.3), seed=9)
    for d, fd in (("s1", feed), ("s2", feed), ("s3", replace(feed, seed=10)),
                  # no error (whatever covariance says) is the exact feed: the bag of every earlier version
                  ("quiet", Feed(error=ErrorModel(covariance=False, drift_tau_s=5.0))), ("exact", Feed())):
        (root / d).mkdir()
        write_bag(scenes, root / d / "bag", feed=fd)      # (the storage file's name is part of the bytes)
    f = lambda d: mcap(root / d / "bag")  # noqa: E731
    assert f("s1") == f("s2") != f("s3")
    assert Feed(error=ErrorModel(covariance=False)).exact and not feed.exact
    assert f("quiet") == f("exact")
    assert raw_messages(root / "exact" / "bag", "/tracked_vehicles") == raw_messages(clean, "/tracked_vehicles")


@pytest.mark.parametrize("timing", [
    Feed(rate=12.5, jitter_ms=20.0, drop=0.1, latency_jitter_ms=40.0, seed=4),
    Feed(input_type="odometry", drop=0.1, latency_jitter_ms=80.0, seed=2)], ids=["arrays", "odometry"])
def test_errors_leave_the_feed_timing_as_without_them(ngsim, timing):
    scenes, _, root = ngsim
    name = timing.input_type
    write_bag(scenes, root / f"t_{name}", feed=timing)
    write_bag(scenes, root / f"n_{name}", feed=replace(timing, error=ErrorModel(white_m=0.5, drift_m=1.0,
                                                                                   heading_deg=2.0)))
    topic = ODOMETRY_TOPIC if name == "odometry" else "/tracked_vehicles"
    a, b = messages(root / f"t_{name}", topic), messages(root / f"n_{name}", topic)
    assert [(t, s, [v["id"] for v in vs]) for t, s, vs in a] == [(t, s, [v["id"] for v in vs]) for t, s, vs in b]
    err = errors(b, a)
    assert 0.8 < pooled(err, 1).std() < 1.5                    # hypot(0.5, 1.0) = 1.12, on re-timed states
    assert_covariances(b, 0.5 ** 2 + 1.0 ** 2, math.radians(2.0) ** 2, 0.0)
    gt_a = json.loads((root / f"t_{name}" / "ground_truth.json").read_text())
    gt_b = json.loads((root / f"n_{name}" / "ground_truth.json").read_text())
    assert [(g["first_stamp_ns"], g["last_stamp_ns"], g["frames"]) for g in gt_a["segments"]] == \
        [(g["first_stamp_ns"], g["last_stamp_ns"], g["frames"]) for g in gt_b["segments"]]


def test_ground_truth_scores_the_original_samples_and_records_the_error(ngsim):
    scenes, _, root = ngsim
    model = ErrorModel(drift_m=1.5, drift_tau_s=20.0, heading_deg=3.0)
    write_bag(scenes, root / "gt_clean", feed=Feed(drop=0.1, seed=1))
    write_bag(scenes, root / "gt_noisy", feed=Feed(error=model, seed=1))
    gt_c = json.loads((root / "gt_clean" / "ground_truth.json").read_text())
    gt_n = read_bag(root / "gt_noisy").ground_truth
    for key in ("samples", "after_change"):
        assert gt_n[key]["rows"] == gt_c[key]["rows"] and gt_n[key]["rows"]
    S, _ = ground_truth_samples(gt_n)
    original = build_samples(scenes, "target.v1")
    for k in ("y", "vehicle", "t_end", "lane_id"):
        assert np.array_equal(getattr(S, k), getattr(original, k)), k
    assert gt_n["feed"]["error"] == model.to_dict() and gt_c["feed"]["error"] == ErrorModel().to_dict()
    assert "drift 1.5 m (20 s)" in gt_n["feed"]["description"]
    readme = (root / "gt_noisy" / "README.md").read_text()
    assert "| position error, drift | first-order Gauss-Markov per vehicle and axis, std 1.5 m, correlation " \
           "time 20 s |" in readme and "| heading error | white Gaussian, std 3 degrees |" in readme
    assert "[0] = [7] = 2.25 m^2" in readme


# ---------------------------------------------------------------------- settings (no data needed)
@pytest.mark.parametrize("args, option", [
    (["--white-m", "-1"], "--white-m"), (["--drift-m", "nan"], "--drift-m"), (["--drift-tau-s", "0"], "--drift-tau-s"),
    (["--heading-deg", "90"], "--heading-deg"), (["--speed-mps", "inf"], "--speed-mps")])
def test_bad_error_options_are_refused_in_one_line(tmp_path, capsys, args, option):
    # refused before any data is read (the data folder does not even exist)
    assert cli.main(["bag", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "b"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("driving-intention bag: error: feed: " + option) and "\n" not in err, err
    assert "Traceback" not in err and not (tmp_path / "b").exists()


def test_error_settings_of_feeds_and_the_api_are_checked(tmp_path):
    with pytest.raises(BagWriteError, match="feed: --white-m must be a number in"):
        write_bag([], tmp_path / "x", feed=Feed(error=ErrorModel(white_m=-0.1)))
    with pytest.raises(BagWriteError, match="covariance must be true or false"):
        Feed(error=ErrorModel(covariance="yes")).validate()
    for bad in ("x:white_m=-1", "x:covariance=maybe", "x:drift_tau_s=0", "x:heading_deg=abc", "x:noise=1", "white2"):
        with pytest.raises(FeedsError):
            parse_variant(bad)


def test_noise_variants_and_groups():
    expected = {"white0.1": (0.1, 0.0, 0.5, True), "white0.3": (0.3, 0.0, 1.0, True),
                "white0.5": (0.5, 0.0, 2.0, True), "white1.0": (1.0, 0.0, 3.0, True),
                "drift0.5": (0.0, 0.5, 1.0, True), "drift1.0": (0.0, 1.0, 2.0, True),
                "drift1.5": (0.0, 1.5, 3.0, True), "drift1.0_nocov": (0.0, 1.0, 2.0, False),
                "white0.3_nocov": (0.3, 0.0, 1.0, False)}
    assert list(NOISE_VARIANTS) == list(expected)
    for name, (w, d, h, c) in expected.items():
        f = NOISE_VARIANTS[name].validate()
        e = f.error
        assert (e.white_m, e.drift_m, e.heading_deg, e.covariance, e.speed_mps) == (w, d, h, c, 0.0), name
        assert e.drift_tau_s == 20.0 and f.rate is None and f.input_type == "tracked_vehicles" and not f.exact
        assert parse_variant(name) == (name, f)
    assert not set(NOISE_VARIANTS) & set(VARIANTS) and all(f.error.clean for f in VARIANTS.values())
    assert parse_feeds(None) == parse_feeds(["timing"]) == list(VARIANTS.items())
    noise = parse_feeds(["noise"])
    assert noise[0] == ("exact", Feed()) and [n for n, _ in noise[1:]] == list(NOISE_VARIANTS)
    both = parse_feeds(["noise", "timing", "white0.3"])        # "exact" and "white0.3" once
    assert [n for n, _ in both] == ["exact", *NOISE_VARIANTS, *[n for n in VARIANTS if n != "exact"]]
    assert set(GROUPS) == {"timing", "noise"}
    name, f = parse_variant("v2x:input_type=odometry,drop=0.1,drift_m=1.2,drift_tau_s=30,heading_deg=2,"
                            "speed_mps=0.2,covariance=0")
    assert (f.input_type, f.drop, f.error) == ("odometry", 0.1, ErrorModel(drift_m=1.2, drift_tau_s=30.0,
                                                                            heading_deg=2.0, speed_mps=0.2,
                                                                            covariance=False))
    for text, want in (("true", True), ("1", True), ("FALSE", False), ("0", False)):
        assert parse_variant(f"c:white_m=0.1,covariance={text}")[1].error.covariance is want
    with pytest.raises(FeedsError, match="two different feeds"):
        parse_feeds(["noise", "white0.3:white_m=0.4"])
    d = NOISE_VARIANTS["drift1.0"].to_dict()
    assert d["error"] == {"white_m": 0.0, "drift_m": 1.0, "drift_tau_s": 20.0, "heading_deg": 2.0, "speed_mps": 0.0,
                          "covariance": True}
    assert "drift 1 m (20 s)" in NOISE_VARIANTS["drift1.0"].describe()
