import numpy as np
import pytest

from driving_intention.lanes import (REL_LEFT, REL_OTHER, REL_RIGHT, REL_SAME, Lane, LaneMap, LaneMapError,
                                     ngsim_lane_map)


def straight(n=3, w=3.5, x0=0.0, x1=100.0):
    lanes = []
    for i in range(n):  # lane 0 is the leftmost; driving towards +x, left = +y
        yl, yr = -i * w, -(i + 1) * w
        lanes.append(Lane(f"L{i}", [[x0, yl], [x1, yl]], [[x0, yr], [x1, yr]],
                          f"L{i-1}" if i > 0 else None, f"L{i+1}" if i < n - 1 else None))
    return LaneMap(lanes)


def test_locate_which_lane_and_offsets():
    m = straight()
    loc = m.locate([10, 50, 99], [-1.0, -5.0, -9.0])
    assert loc.lane.tolist() == [0, 1, 2]
    np.testing.assert_allclose(loc.d1, [1.0, 1.5, 2.0])
    np.testing.assert_allclose(loc.d2, [2.5, 2.0, 1.5])
    np.testing.assert_allclose(loc.d1 + loc.d2, 3.5)
    np.testing.assert_allclose(loc.direction, 0.0)
    np.testing.assert_allclose(loc.s, [10, 50, 99])


def test_off_map_and_tolerance():
    m = straight()
    loc = m.locate([50, 50, 50, 150, np.nan], [0.3, 0.7, -10.8, -1, 0])
    # 0.3 m beyond the left edge is within the 0.5 m tolerance: lane 0 with a negative d1
    assert loc.lane.tolist() == [0, -1, 2, -1, -1]
    assert loc.d1[0] == pytest.approx(-0.3)
    assert np.isnan(loc.d1[1]) and np.isnan(loc.d1[4])


def test_curved_lane_direction_and_signs():
    # a quarter circle to the left (counter-clockwise), centre at origin, lane between r=10 and r=13.5
    a = np.linspace(-np.pi / 2, 0, 40)
    left = np.c_[10 * np.cos(a), 10 * np.sin(a)]
    right = np.c_[13.5 * np.cos(a), 13.5 * np.sin(a)]
    m = LaneMap([Lane("c", left, right)])
    ang = np.deg2rad(-45)
    r = 11.0
    loc = m.locate([r * np.cos(ang)], [r * np.sin(ang)])
    assert loc.lane[0] == 0
    assert loc.d1[0] == pytest.approx(1.0, abs=0.01)
    assert loc.d2[0] == pytest.approx(2.5, abs=0.01)
    # driving direction on a CCW circle at -45 deg is +45 deg
    assert loc.direction[0] == pytest.approx(np.deg2rad(45), abs=np.deg2rad(2.5))


def test_relations_include_successors():
    w = 3.5
    lanes = [
        Lane("a1", [[0, 0], [50, 0]], [[0, -w], [50, -w]], right_neighbour="b1", successors=["a2"]),
        Lane("a2", [[50, 0], [100, 0]], [[50, -w], [100, -w]]),
        Lane("b1", [[0, -w], [50, -w]], [[0, -2 * w], [50, -2 * w]], successors=["b2"]),
        Lane("b2", [[50, -w], [100, -w]], [[50, -2 * w], [100, -2 * w]], left_neighbour="a2"),
    ]
    m = LaneMap(lanes)
    i = m.index
    assert m.relation(i["a1"], i["a2"]) == REL_SAME
    assert m.relation(i["a2"], i["a1"]) == REL_SAME
    assert m.relation(i["a1"], i["b1"]) == REL_RIGHT
    assert m.relation(i["a1"], i["b2"]) == REL_RIGHT       # diagonal through the split
    assert m.relation(i["b1"], i["a2"]) == REL_LEFT        # one-sided link made symmetric
    assert m.relation(i["b2"], i["b2"]) == REL_SAME
    assert not m.has_left[i["a1"]] and m.has_right[i["a1"]]
    assert m.has_left[i["b1"]] and not m.has_right[i["b2"]]


def test_ngsim_map_matches_the_12ft_rule(rng):
    m = ngsim_lane_map()
    local_x = rng.uniform(0.01, 8 * 3.6576 - 0.01, 500)
    local_y = rng.uniform(0, 640, 500)
    loc = m.locate(local_y, -local_x)
    expected = np.floor(local_x / 3.6576).astype(int) + 1
    assert [int(m.lanes[i].lane_id) for i in loc.lane] == expected.tolist()
    np.testing.assert_allclose(loc.d1, local_x - (expected - 1) * 3.6576, atol=1e-9)
    assert m.relation(0, 1) == REL_RIGHT and m.relation(1, 0) == REL_LEFT and m.relation(0, 2) == REL_OTHER


def test_yaml_round_trip(tmp_path):
    m = straight()
    m.to_yaml(tmp_path / "m.yaml")
    m2 = LaneMap.load(tmp_path / "m.yaml")
    assert m2.digest() == m.digest()
    assert m2.locate([50], [-5]).lane[0] == 1


def test_missing_lane_map_file(tmp_path):
    with pytest.raises(LaneMapError, match="not found"):
        LaneMap.load(tmp_path / "none.yaml")
