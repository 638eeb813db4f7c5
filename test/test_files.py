"""Broken files are refused with a message naming the problem (and the file and place), never by a
crash, and no code from a file is ever run: model files, lane maps, the node's parameter files,
dataset files and bags. One bad scene of a folder or a bag is reported and skipped unless strict."""
from __future__ import annotations

import json
import pickle
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from driving_intention.datasets import DatasetError, load_folder
from driving_intention.datasets.commonroad import CommonRoadError, read_scene
from driving_intention.datasets.ngsim_csv import NgsimCsvError, read_vehicle
from driving_intention.lanes import Lane, LaneMap, LaneMapError, ngsim_lane_map
from driving_intention.models import ModelError, load_model, save_model
from driving_intention.paths import default_model_path
from helpers import small_model

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------- model files
def _arrays(src):
    with np.load(src, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _write(dst, arrays, header_change=None, raw_meta=None):
    if header_change is not None or raw_meta is not None:
        if raw_meta is None:
            h = json.loads(arrays["__meta__"].tobytes())
            header_change(h)
            raw_meta = json.dumps(h).encode()
        arrays = {**arrays, "__meta__": np.frombuffer(raw_meta, dtype=np.uint8)}
    np.savez(dst, **arrays)
    return dst


def _set(name, fn):
    def change(a):
        a[name] = fn(np.array(a[name]))
    return change


# (name, source model, array change, header change, expected message)
MODEL_CASES = [
    # the logistic decision of the bundled default model
    ("W shape", "default", _set("decision.W", lambda w: w[:, :-1]), None, "decision.W has shape"),
    ("W nan", "default", _set("decision.W", lambda w: np.where(w == w.flat[0], np.nan, w)), None, "non-finite"),
    ("W inf", "default", _set("decision.b", lambda b: b + np.inf), None, "non-finite"),
    ("b missing", "default", lambda a: a.pop("decision.b"), None, "needs the arrays decision.W and decision.b"),
    ("suffix steps", "default", None, lambda h: h["decision"].update(suffix_steps=[0, 3]), "suffix_steps"),
    ("suffix type", "default", None, lambda h: h["decision"].update(suffix_steps="9"), "suffix_steps"),
    ("topology mask", "default", None, lambda h: h["decision"].update(topology_mask="yes"), "topology_mask"),
    ("class value", "default", _set("component_class", lambda c: np.where(c == c[0], 5, c)), None,
     "component_class must give one of 0, 1, 2"),
    ("class float", "default", _set("component_class", lambda c: c.astype(float)), None, "component_class"),
    ("class length", "default", _set("component_class", lambda c: c[:-1]), None, "component_class"),
    ("class unused", "default", _set("component_class", lambda c: np.full_like(c, 2)), None, "use every intention"),
    ("class missing", "default", lambda a: a.pop("component_class"), None, "component_class is missing"),
    ("prob rows", "default", _set("startprob", lambda p: p * 0.5), None, "startprob rows must sum to 1"),
    ("neg weights", "default", _set("weights", lambda w: w * np.where(np.arange(w.shape[-1]) == 0, -1, 1)), None,
     "negative probabilities"),
    ("means shape", "default", _set("means", lambda m: m[..., :-1]), None, "means has shape"),
    ("0-d mean", "default", _set("mean", lambda m: np.array(1.0)), None, "mean has shape"),
    # a discrete model
    ("emission rows", "discrete", _set("emissionprob", lambda e: e * 2), None, "emissionprob rows must sum to 1"),
    ("codebook nan", "discrete", _set("codebook", lambda c: np.where(c == c.flat[0], np.nan, c)), None,
     "codebook has non-finite"),
    ("codebook shape", "discrete", _set("codebook", lambda c: c[:, :-1]), None, "codebook has shape"),
    # header fields of the wrong type
    ("kind type", "continuous", None, lambda h: h.update(kind=5), "header field 'kind' must be a string"),
    ("feature set type", "continuous", None, lambda h: h.update(feature_set=["target.v1"]),
     "header field 'feature_set' must be a string"),
    ("decision type", "continuous", None, lambda h: h.update(decision=["bayes"]),
     "header field 'decision' must be a mapping"),
    ("meta type", "continuous", None, lambda h: h.update(meta="x"), "header field 'meta' must be a mapping"),
    ("settings type", "continuous", None, lambda h: h["meta"].update(settings=[1]), "meta.settings must be a mapping"),
    ("region", "continuous", None, lambda h: h["meta"]["settings"].update(region={"l1": -1.0}), "region"),
    ("region key", "continuous", None, lambda h: h["meta"]["settings"].update(region={"nope": 1.0}), "region"),
    ("smooth type", "continuous", None, lambda h: h["meta"]["settings"].update(smooth_s="abc"), "smooth_s"),
    ("version", "continuous", None, lambda h: h.update(version="1"), "version '1' is not supported"),
]


def _source(kind, tmp_path):
    if kind == "default":
        return default_model_path()
    return save_model(small_model(kind), tmp_path / f"{kind}.npz")


@pytest.mark.parametrize("name, kind, change, header, msg", MODEL_CASES, ids=[c[0] for c in MODEL_CASES])
def test_broken_model_files_are_refused_with_the_problem_named(tmp_path, name, kind, change, header, msg):
    a = _arrays(_source(kind, tmp_path))
    if change:
        change(a)
    bad = _write(tmp_path / "bad.npz", a, header_change=header)
    with pytest.raises(ModelError, match=msg) as e:
        load_model(bad)
    assert "bad.npz" in str(e.value)


def test_model_file_containers_are_checked_before_anything_is_loaded(tmp_path, monkeypatch):
    import driving_intention.models.modelfile as mf
    src = save_model(small_model("continuous"), tmp_path / "ok.npz")
    arrays = _arrays(src)
    marker = tmp_path / "executed"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    cases = {}
    (tmp_path / "empty.npz").write_bytes(b"")
    cases["empty.npz"] = "not an .npz"
    for proto in (0, 1, 2, 5):
        (tmp_path / f"p{proto}.npz").write_bytes(pickle.dumps(Evil(), protocol=proto))
        cases[f"p{proto}.npz"] = "pickle|not an .npz"
    with zipfile.ZipFile(tmp_path / "member.npz", "w") as z:     # a member that is not an array
        for k, v in arrays.items():
            z.writestr(f"{k}.npy", b"not an npy array" if k == "mean" else _npy(v))
    cases["member.npz"] = "member 'mean' is not a .npy array"
    with zipfile.ZipFile(tmp_path / "extra.npz", "w") as z:      # a pickle riding along
        for k, v in arrays.items():
            z.writestr(f"{k}.npy", _npy(v))
        z.writestr("payload.pkl", pickle.dumps(Evil()))
    cases["extra.npz"] = "not .npy arrays"
    _write(tmp_path / "meta_json.npz", arrays, raw_meta=b"{not json")
    cases["meta_json.npz"] = "not valid JSON"
    _write(tmp_path / "meta_list.npz", arrays, raw_meta=b"[1, 2]")
    cases["meta_list.npz"] = "must be a JSON object"
    np.savez(tmp_path / "meta_dtype.npz", **{**arrays, "__meta__": np.zeros(3)})
    cases["meta_dtype.npz"] = "1-D uint8"
    obj = dict(arrays, scale=np.array([Evil()], dtype=object))
    np.savez(tmp_path / "object.npz", **obj)
    cases["object.npz"] = "pickle"
    (tmp_path / "dir.npz").mkdir()
    cases["dir.npz"] = "not a file"
    data = src.read_bytes()
    for cut in (10, len(data) // 3, len(data) - 5):
        (tmp_path / f"cut{cut}.npz").write_bytes(data[:cut])
        cases[f"cut{cut}.npz"] = "truncated or corrupt|unreadable"
    for f, msg in cases.items():
        with pytest.raises(ModelError, match=msg):
            load_model(tmp_path / f)
    assert not marker.exists()                          # no code from a file ever ran
    monkeypatch.setattr(mf, "MAX_UNPACKED_BYTES", 1000)  # a (zip-bomb sized) file is refused before unpacking
    with pytest.raises(ModelError, match="would unpack to"):
        load_model(src)


def _npy(a) -> bytes:
    import io
    b = io.BytesIO()
    np.save(b, a, allow_pickle=False)
    return b.getvalue()


# ---------------------------------------------------------------------- lane maps
def _map_text(lanes, **top):
    return json.dumps({"format": "driving_intention/lane_map", "version": 1, **top, "lanes": lanes})


def _lane(lid="a", lb=((0, 0), (100, 0)), rb=((0, -3.5), (100, -3.5)), **kw):
    bound = lambda b: b if isinstance(b, str) else [list(p) for p in b]  # noqa: E731
    return {"id": lid, "left_bound": bound(lb), "right_bound": bound(rb), **kw}


LANE_CASES = [
    ("zero length", [_lane(lb=((5, 0), (5, 0)), rb=((5, -3), (5, -3)))], "zero length"),
    ("tiny", [_lane(lb=((0, 0), (1e-7, 0)), rb=((0, -3), (1e-7, -3)))], "zero length"),
    ("reversed bound", [_lane(rb=((100, -3.5), (0, -3.5)))], "opposite directions"),
    ("swapped bounds", [_lane(lb=((0, -3.5), (100, -3.5)), rb=((0, 0), (100, 0)))], "left bound lies to the right"),
    ("crossing bounds", [_lane(lb=((0, 0), (50, 0), (100, -4)), rb=((0, -3.5), (50, -3.5), (100, 0.5)))],
     "outline intersects itself"),
    ("loop", [_lane(lb=((0, 0), (50, 0), (50, 6), (40, -1.5), (100, 0)))], "outline intersects itself"),
    ("fold back", [_lane(lb=((0, 0), (60, 0), (30, 0.5), (100, 0)))], "folds back"),
    ("nan", [_lane(lb=((0, 0), (float("nan"), 0)))], "non-finite coordinates"),
    ("inf", [_lane(rb=((0, -3.5), (float("inf"), -3.5)))], "non-finite coordinates"),
    ("huge", [_lane(lb=((0, 0), (1e12, 0)), rb=((0, -3.5), (1e12, -3.5)))], "beyond"),
    ("huge grid", [_lane(lb=((0, 0), (5e7, 5e7)), rb=((3, -3), (5e7 + 3, 5e7 - 3)))], "grid cells"),
    ("one point", [_lane(lb=((0, 0),))], "at least 2 points"),
    ("3-d points", [_lane(lb=((0, 0, 0), (100, 0, 0)))], "list of \\[x, y\\] points"),
    ("string bound", [_lane(lb="abc")], "not a list of|list of \\[x, y\\] points"),
    ("number bound", [{"id": "a", "left_bound": 5, "right_bound": [[0, -3], [9, -3]]}], "list of \\[x, y\\] points"),
    ("no id", [{"left_bound": [[0, 0], [9, 0]], "right_bound": [[0, -3], [9, -3]]}], "misses the field 'id'"),
    ("id type", [_lane(lid=[1])], "id must be a non-empty string or integer"),
    ("empty id", [_lane(lid="")], "id must be a non-empty string or integer"),
    ("bool id", [_lane(lid=True)], "id must be a non-empty string or integer"),
    ("duplicate ids", [_lane(), _lane(lb=((0, -3.5), (100, -3.5)), rb=((0, -7), (100, -7)))], "repeated lane ids"),
    ("neighbour type", [_lane(left=1.5)], "left must be a lane id or null"),
    ("own neighbour", [_lane(right="a")], "right_neighbour is the lane itself"),
    ("unknown neighbour", [_lane(left="zz")], "not a lane of the map"),
    ("successors type", [_lane(successors="b")], "successors must be a list"),
    ("unknown successor", [_lane(successors=["b"])], "successor/predecessor 'b' is not a lane"),
    ("lane not a mapping", [[1, 2]], "lanes\\[0\\] must be a mapping"),
]


@pytest.mark.parametrize("name, lanes, msg", LANE_CASES, ids=[c[0] for c in LANE_CASES])
def test_degenerate_lane_maps_are_refused(tmp_path, name, lanes, msg):
    p = tmp_path / "bad.json"
    p.write_text(_map_text(lanes))
    with pytest.raises(LaneMapError, match=msg) as e:
        LaneMap.load(p)
    assert "bad.json" in str(e.value)


@pytest.mark.parametrize("text, msg", [
    ("format: nope\n", "'format'"),
    ("format: driving_intention/lane_map\nversion: 7\nlanes: []\n", "version"),
    ("format: driving_intention/lane_map\nversion: 1\nlanes: []\n", "non-empty"),
    ("format: driving_intention/lane_map\nversion: 1\nlanes:\n- id: a\n  left_bound: [[0,0],[1,0]]\n", "right_bound"),
    ("format: driving_intention/lane_map\nversion: 1\nlanes:\n- id: a\n  left_bound: [[0,0]]\n  right_bound: [[0,-3],[1,-3]]\n",
     "at least 2"),
    ("format: driving_intention/lane_map\nversion: 1\nlanes:\n- id: a\n  left_bound: [[0,0],[9,0]]\n  right_bound: [[0,0],[9,0]]\n",
     "coincide"),
    ("format: driving_intention/lane_map\nversion: 1\nlanes:\n- id: a\n  left_bound: [[0,-3],[9,-3]]\n  right_bound: [[0,0],[9,0]]\n",
     "left bound lies to the right"),
    ("format: driving_intention/lane_map\nversion: 1\nlanes:\n- id: a\n  left_bound: [[0,0],[9,0]]\n  right_bound: [[0,-3],[9,-3]]\n  left: zz\n",
     "not a lane"),
    ("format: driving_intention/lane_map\nversion: 1\nlanes:\n- id: a\n  left_bound: [[0,0],[x,0]]\n  right_bound: [[0,-3],[9,-3]]\n",
     "not a list of"),
    ("- just a list\n", "mapping"),
    ("format: [unclosed\n", "not valid YAML"),
    ('{"version": 1, "lanes": []}', "'format' must be"),
    ('{"format": "driving_intention/lane_map", "version": "1", "lanes": []}', "unsupported lane map version"),
    ('{"format": "driving_intention/lane_map", "version": 1}', "'lanes' must be a non-empty list"),
    ('{"format": "driving_intention/lane_map", "version": 1, "lanes": {"a": 1}}', "'lanes' must be a non-empty list"),
    (_map_text([_lane()], frame_id=5), "'frame_id' must be a string"),
    ('{"format": ', "not valid YAML/JSON"),
    ('{"lanes": ' + "[" * 50_000 + "]" * 50_000 + "}", "not valid YAML/JSON|nested|recursion"),
    # files that are no lane map still fail when defects are repaired (test_lanelet2_map.py)
    ("just some text\n", "expected a mapping"),
    ("name: a config, not a map\nlanes: 3\n", "'format' must be"),
    ('{"format": "driving_intention/lane_map", "version": 1, "lanes": [{"id": "a", "left_bound": [[0, 0], '
     '[2e8, 0]], "right_bound": [[0, -3], [2e8, -3]]}, {"id": "b", "left_bound": [[0, -3], [9, -3]], '
     '"right_bound": [[0, -6], [9, -6]]}]}', "beyond"),
])
def test_malformed_lane_map_files_are_refused(tmp_path, text, msg):
    p = tmp_path / ("bad.json" if text.startswith("{") else "bad.yaml")
    p.write_text(text)
    with pytest.raises(LaneMapError, match=msg):
        LaneMap.load(p)


def test_binary_lane_map_file(tmp_path):
    p = tmp_path / "bin.yaml"
    p.write_bytes(b"\xff\xfe\x00garbage\x80")
    with pytest.raises(LaneMapError, match="cannot read|not valid"):
        LaneMap.load(p)


def test_valid_unusual_lanes_still_load():
    """What the checks must not refuse: a tapered lane, a curve, a full ring, noisy tiny segments."""
    a = np.linspace(0, 2 * np.pi, 120)[:-1]
    noisy = np.c_[np.linspace(0, 100, 300), 1e-3 * np.sin(np.arange(300) * 2.0)]
    lm = LaneMap([Lane("taper", [[0, 0], [100, 0]], [[0, 0], [100, -3.5]]),
                  Lane("ring", np.c_[300 + 10 * np.cos(a), 10 * np.sin(a)], np.c_[300 + 13.5 * np.cos(a),
                                                                                   13.5 * np.sin(a)]),
                  Lane("noisy", noisy + [0, 50], noisy + [0, 46.5])])
    assert lm.locate([50, 300 + 11.5 * np.cos(1.0), 50], [-1, 11.5 * np.sin(1.0), 48]).lane.tolist() == [0, 1, 2]
    assert ngsim_lane_map().locate([10], [-1.0]).lane[0] == 0


def test_lane_map_query_far_outside_is_off_map():
    lm = ngsim_lane_map()
    loc = lm.locate([1e300, -1e20, 1e15, np.nan, 10.0], [0.0, -1.0, -1.0, -1.0, np.inf])
    assert loc.lane.tolist() == [-1] * 5 and np.all(np.isnan(loc.d1))


# ---------------------------------------------------------------------- the node's parameter files
def _start(params=None, params_text=None, tmp_path=None, timeout=30):
    from driving_intention.ros.launcher import Predictor
    from ros_util import topics
    extra = []
    if params_text is not None:
        f = tmp_path / "extra.yaml"
        f.write_text(params_text)
        extra = ["--params-file", str(f)]
    p = Predictor({**topics(), **(params or {})}, extra_args=extra)
    p.start()
    try:
        rc = p.proc.wait(timeout)
    except subprocess.TimeoutExpired:
        rc = None
    p.stop()
    log = p.log()
    p._dir.cleanup()
    return rc, log


PARAM_CASES = [
    ({"stale_s": "abc"}, None, "parameter stale_s must be a number, got 'abc'"),
    ({"max_vehicles": 2.5}, None, "parameter max_vehicles must be an integer, got 2.5"),
    ({"publish_markers": "yes"}, None, "parameter publish_markers must be true or false"),
    ({"log_prior": "x"}, None, "parameter log_prior must be a list of numbers"),
    ({"frame_id": 5}, None, "parameter frame_id must be a string"),
    ({"output_topic": "bad topic!"}, None, "parameter output_topic = 'bad topic!': Invalid topic name"),
    ({"input_qos_depth": 0}, None, "parameter input_qos_depth must be a positive integer"),
    ({"hysteresis": 1.5}, None, "hysteresis must be in [0, 1)"),
    ({"max_vehicles": 0}, None, "max_vehicles must be a positive integer"),
    ({"odometry_length": float("nan")}, None, "odometry_length must be a non-negative number"),
    (None, "/**:\n  ros__parameters:\n    stale_s: [unclosed\n", "cannot initialise ROS (arguments / parameters file)"),
    (None, "/**:\n  ros__parameters:\n    log_prior: [1, 'a', 2]\n", "cannot initialise ROS"),
    (None, "just a string\n", "expected a mapping '<node name or /**>: ros__parameters: ...'"),
    (None, "/**:\n  parameters:\n    stale_s: 3.0\n", "holds no 'ros__parameters' mapping"),
    (None, "driving_intention_predictor:\n  ros__parameters:\n    stale_s: -2.0\n",
     "stale_s must be a non-negative number"),
]


@pytest.mark.ros
@pytest.mark.parametrize("params, text, msg", PARAM_CASES, ids=[str(c[0] or c[1])[:30] for c in PARAM_CASES])
def test_bad_node_parameters_fail_start_up_clearly(ros, tmp_path, params, text, msg):
    rc, log = _start(params, text, tmp_path)
    assert rc == 2, log
    assert "start-up failed" in log and msg in log, log
    assert "Traceback" not in log and "predictor ready" not in log


def test_params_file_check_accepts_namespaced_files(tmp_path):
    from driving_intention.ros.node import params_file_problem
    f = tmp_path / "p.yaml"
    f.write_text("ns:\n  driving_intention_predictor:\n    ros__parameters:\n      stale_s: 2.0\n")
    assert params_file_problem(["x", "--ros-args", "--params-file", str(f)]) is None
    f.write_text("- a list\n")
    assert "expected a mapping" in params_file_problem(["--params-file", str(f)])


@pytest.mark.ros
def test_unknown_parameters_warn_and_ints_are_valid_doubles(ros, tmp_path):
    from driving_intention.ros.launcher import Predictor
    from ros_util import topics
    with Predictor({**topics(), "stale_sec": 3.0, "stale_s": 3, "log_prior": [0, 0, 0]}) as p:
        p.wait_ready()
        log = p.log()
    assert "unknown parameter(s) ['stale_sec'] ignored" in log and "Traceback" not in log


# ---------------------------------------------------------------------- dataset readers
HEAD = "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,local_x(m),local_y(m),v_Vel(m),v_Acc(m)\n"


def _csv_rows(n=60, vid=1):
    return "".join(f"{vid},{i},{n},{1000 + 100 * i},5.0,{10.0 + i},10.0,0\n" for i in range(n))


@pytest.mark.parametrize("body, msg", [
    (HEAD + _csv_rows(5) + "1,6,7,1600,5.0", "line 7: malformed row"),                  # truncated mid-row
    (HEAD + _csv_rows(5) + "1,6,7,1600,nan,16.0,10.0,0\n", "line 7: non-finite value"),
    (HEAD + _csv_rows(5) + "1,6,7,1600,5.0,inf,10.0,0\n", "line 7: non-finite value"),
    (HEAD + _csv_rows(3) + "1,4,7,1100,5.0,13.0,10.0,0\n", "lines 3 and 5 have the same time"),
    (HEAD + "1,1,2,1000,5.0,\"" + "x" * 200_000 + "\",10.0,0\n", "line 2: malformed"),
    (HEAD + _csv_rows(2) + "2,3,3,1300,5.0,13.0,10.0,0\n", "one vehicle per file"),
    (HEAD, "no data rows"),
    ("", "empty file"),
])
def test_malformed_ngsim_csv_names_file_and_line(tmp_path, body, msg):
    p = tmp_path / "7.csv"
    p.write_text(body)
    with pytest.raises(NgsimCsvError, match=msg) as e:
        read_vehicle(p)
    assert "7.csv" in str(e.value)


def test_binary_ngsim_csv(tmp_path):
    p = tmp_path / "8.csv"
    p.write_bytes(HEAD.encode() + b"\xff\xfe\x00\x81" * 50)
    with pytest.raises(NgsimCsvError, match="8.csv"):
        read_vehicle(p)


def test_one_bad_csv_in_a_folder_is_reported_and_skipped(tmp_path):
    for v in (1, 2, 3):
        (tmp_path / f"{v}.csv").write_text(HEAD + _csv_rows(60, v))
    (tmp_path / "4.csv").write_text(HEAD + _csv_rows(5, 4) + "4,6,7,1600,5.0")
    res = load_folder(tmp_path)
    assert len(res.scenes) == 3 and len(res.errors) == 1 and "4.csv: line 7" in res.errors[0]
    with pytest.raises(DatasetError, match="4.csv: line 7"):
        load_folder(tmp_path, strict=True)


def _nth(s, pattern, new, n):
    """Replace the n-th (1-based) match of a regex."""
    import re
    m = list(re.finditer(pattern, s))[n - 1]
    return s[:m.start()] + new + s[m.end():]


def _declare(s, encoding):
    decl = f'<?xml version="1.0" encoding="{encoding}"?>'
    return decl + s[s.index("?>") + 2:] if s.startswith("<?xml") else decl + "\n" + s


@pytest.mark.parametrize("edit, msg", [
    (lambda s: s.replace('commonRoadVersion="2018b"', 'commonRoadVersion="2099z"'), "not supported"),
    (lambda s: s.replace('timeStepSize="0.1"', 'timeStepSize="abc"'), "timeStepSize"),
    (lambda s: s.replace("<velocity>", "<speed>", 1).replace("</velocity>", "</speed>", 1), "<velocity> is missing"),
    (lambda s: s.replace("<x>", "<x>zz", 1), "not a number"),
    (lambda s: _nth(s, r"<x>[^<]*</x>", "<x>nan</x>", 1), "point 0 x is not a finite number"),
    (lambda s: _nth(s, r"<exact>[^<]*</exact>", "<exact>inf</exact>", 3), "is not a finite number"),
    (lambda s: _nth(s, r"<length>[^<]*</length>", "<length>-4.5</length>", 1), "length/width must be positive"),
    (lambda s: _declare(s, "no-such-encoding"), "malformed XML|cannot read"),
    (lambda s: s[: len(s) // 3], "malformed XML"),
])
def test_malformed_commonroad_values_name_the_place(commonroad_dir, tmp_path, edit, msg):
    src = sorted(commonroad_dir.glob("*.xml"))[0]
    p = tmp_path / "bad.xml"
    p.write_text(edit(src.read_text()))
    with pytest.raises(CommonRoadError, match=msg) as e:
        read_scene(p)
    assert "bad.xml" in str(e.value)
    assert load_folder(_with(commonroad_dir, tmp_path, p)).errors


def _with(commonroad_dir, tmp_path, bad):
    d = tmp_path / "folder"
    d.mkdir(exist_ok=True)
    shutil.copy(sorted(commonroad_dir.glob("*.xml"))[1], d)
    shutil.copy(bad, d / "zz_bad.xml")
    return d


# ---------------------------------------------------------------------- bags
def _scenes(n=3, T=12.0):
    from driving_intention.tracks import Scene, Track
    lm = ngsim_lane_map()
    t = np.round(np.arange(0, T, 0.1), 6)
    out = []
    for s in range(n):
        trs = [Track(f"s{s}v{i}", t, 10 + 15 * t, np.full(t.size, -(i + 0.5) * 3.6576), np.zeros(t.size),
                     np.full(t.size, 15.0), 4.5, 1.8) for i in range(3)]
        out.append(Scene(f"scene{s}", trs, lm, group=f"scene{s}", dt=0.1))
    return out


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory):
    from driving_intention.ros.bag import write_bag
    d = tmp_path_factory.mktemp("bags")
    write_bag(_scenes(), d / "ok")
    return d / "ok"


def _rewrite(src: Path, dst: Path, change):
    """Copy a bag message by message; ``change(topic, index, raw) -> raw`` edits the input messages."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    from driving_intention.ros.bag import qos, typestore
    ts = typestore()
    w = Writer(dst, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
    w.open()
    k = 0
    with AnyReader([src]) as r:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ts,
                                        offered_qos_profiles=[qos(c.topic != "/tracked_vehicles")])
                 for c in r.connections}
        for c, t, raw in r.messages():
            raw = bytes(raw)
            if c.topic == "/tracked_vehicles":
                raw = change(ts, k, raw)
                k += 1
            w.write(conns[c.id], t, raw)
    w.close()
    return dst


def _nan_x(index):
    def change(ts, k, raw):
        if k != index:
            return raw
        msg = ts.deserialize_cdr(raw, "driving_intention_msgs/msg/TrackedVehicleArray")
        msg.vehicles[0].pose.pose.position.x = float("nan")
        return bytes(ts.serialize_cdr(msg, "driving_intention_msgs/msg/TrackedVehicleArray"))
    return change


def test_bag_with_a_bad_scene_is_reported_and_skipped_unless_strict(good_bag, tmp_path):
    from driving_intention.datasets.rosbag import BagError, read_bag
    n_frames = 120
    bad = _rewrite(good_bag, tmp_path / "nan", _nan_x(n_frames + 30))          # a frame of scene1
    res = load_folder(bad)
    assert [s.scene_id for s in res.scenes] == ["scene0", "scene2"]
    assert len(res.errors) == 1 and "scene 'scene1'" in res.errors[0] and "non-finite" in res.errors[0]
    assert "s1v0" in res.errors[0] and "at stamp" in res.errors[0]
    with pytest.raises(DatasetError, match="scene1"):
        load_folder(bad, strict=True)
    with pytest.raises(BagError, match="scene1"):
        read_bag(bad)                      # read_bag is strict by default (replay relies on it)
    cut = _rewrite(good_bag, tmp_path / "cut", lambda ts, k, raw: raw[:40] + b"\xff" * 3 if k == 2 * n_frames + 5 else raw)
    res = load_folder(cut)
    assert [s.scene_id for s in res.scenes] == ["scene0", "scene1"]
    assert any("unreadable" in e and "TrackedVehicleArray" in e for e in res.errors)
    assert any("scene 'scene2'" in e and "observations" in e for e in res.errors)


def test_damaged_bag_files_are_errors_naming_the_bag(good_bag, tmp_path):
    from driving_intention.datasets.rosbag import BagError, read_bag
    storage = next(p for p in good_bag.iterdir() if p.suffix == ".mcap")
    for name, mutate in [("truncated", lambda d: d[: len(d) // 2]),
                         ("flipped", lambda d: d[: len(d) // 2] + bytes(b ^ 0xFF for b in d[len(d) // 2:len(d) // 2 + 300])
                          + d[len(d) // 2 + 300:]),
                         ("empty", lambda d: b"")]:
        dst = tmp_path / name
        shutil.copytree(good_bag, dst)
        (dst / storage.name).write_bytes(mutate(storage.read_bytes()))
        for strict in (True, False):
            with pytest.raises(BagError, match=name):
                read_bag(dst, strict=strict)
        with pytest.raises(DatasetError, match=name):
            load_folder(dst)
    dst = tmp_path / "meta"
    shutil.copytree(good_bag, dst)
    (dst / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(BagError, match="cannot open"):
        read_bag(dst)
