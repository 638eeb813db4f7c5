import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from driving_intention.datasets import DatasetError, detect, load_folder
from driving_intention.datasets.commonroad import read_scene
from driving_intention.datasets.ngsim_csv import NgsimCsvError, read_vehicle


def to_2020a(src: Path, dst: Path) -> Path:
    """Rewrite a real 2018b scene in the 2020a layout (dynamicObstacle, lineMarking, location, tags)."""
    tree = ET.parse(src)
    root = tree.getroot()
    root.set("commonRoadVersion", "2020a")
    root.insert(0, ET.fromstring("<location><geoNameId>-999</geoNameId><gpsLatitude>999</gpsLatitude>"
                                 "<gpsLongitude>999</gpsLongitude></location>"))
    root.insert(1, ET.fromstring("<scenarioTags><Highway/><MultiLane/></scenarioTags>"))
    for ll in root.findall("lanelet"):
        for b in ("leftBound", "rightBound"):
            ET.SubElement(ll.find(b), "lineMarking").text = "dashed"
        ET.SubElement(ll, "laneletType").text = "mainCarriageWay"
    for ob in root.findall("obstacle"):
        role = ob.find("role")
        if role is not None and role.text == "dynamic":
            ob.tag = "dynamicObstacle"
            ob.remove(role)
            for st in ob.iter("state"):
                ET.SubElement(st, "yawRate").append(ET.fromstring("<exact>0.0</exact>"))
    tree.write(dst, encoding="utf-8", xml_declaration=True)
    return dst


def test_commonroad_2018b_real_files(commonroad_dir):
    res = load_folder(commonroad_dir, strict=True)
    assert res.kind == "commonroad" and len(res.scenes) == 46 and not res.errors
    sc = res.scenes[0]
    assert sc.meta["version"] == "2018b"
    assert len(sc.lane_map.lanes) >= 6 and len(sc.tracks) > 5
    tr = sc.tracks[0]
    assert np.allclose(np.diff(tr.t), 0.1) and 3.0 < tr.length < 20 and 1.0 < tr.width < 3.5
    # every vehicle position is on the lanelet map
    xs = np.concatenate([t.x for t in sc.tracks]); ys = np.concatenate([t.y for t in sc.tracks])
    assert np.mean(sc.lane_map.locate(xs, ys).lane >= 0) > 0.99


def test_commonroad_2020a_reads_the_same(commonroad_dir, tmp_path):
    src = sorted(commonroad_dir.glob("*.xml"))[3]
    a = read_scene(src)
    b = read_scene(to_2020a(src, tmp_path / src.name))
    assert b.meta["version"] == "2020a"
    assert [t.vehicle_id for t in a.tracks] == [t.vehicle_id for t in b.tracks]
    for ta, tb in zip(a.tracks, b.tracks):
        np.testing.assert_array_equal(ta.x, tb.x)
        np.testing.assert_array_equal(ta.heading, tb.heading)
    assert a.lane_map.digest() == b.lane_map.digest()
    assert detect(tmp_path) == "commonroad"


def test_ngsim_csv_real_files(vehicles_dir):
    res = load_folder(vehicles_dir, strict=True)
    assert res.kind == "ngsim_csv" and len(res.scenes) == 298
    sc = res.scenes[0]
    tr = sc.tracks[0]
    assert sc.group == tr.vehicle_id
    # map frame: x = local_y, y = -local_x; the lane rule of EVALUATION.md holds
    import csv
    rows = list(csv.DictReader(open(sc.source)))
    local_x = np.array([float(r["local_x(m)"]) for r in rows])
    np.testing.assert_allclose(tr.y, -local_x)
    lanes = np.floor(local_x / 3.6576).astype(int) + 1
    got = [int(sc.lane_map.lanes[i].lane_id) for i in sc.lane_map.locate(tr.x, tr.y).lane]
    assert np.mean(np.array(got) == lanes) > 0.999
    # heading from displacement: close to the lane direction for highway driving
    assert np.median(np.abs(tr.heading)) < 0.05


def test_detect_rejects_unknown_folders(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        detect(tmp_path / "nope")
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(DatasetError, match="no known dataset format"):
        detect(tmp_path)
    with pytest.raises(DatasetError, match="not a folder"):
        detect(tmp_path / "a.txt")


def test_bad_scene_is_skipped_unless_strict(commonroad_dir, tmp_path):
    for p in sorted(commonroad_dir.glob("*.xml"))[:3]:
        shutil.copy(p, tmp_path / p.name)
    good = (tmp_path / sorted(p.name for p in tmp_path.iterdir())[0]).read_text()
    (tmp_path / "zz_truncated.xml").write_text(good[: len(good) // 2])
    res = load_folder(tmp_path)
    assert len(res.scenes) == 3 and len(res.errors) == 1
    assert "zz_truncated.xml" in res.errors[0] and "malformed XML" in res.errors[0] and "line" in res.errors[0]
    with pytest.raises(DatasetError, match="zz_truncated.xml"):
        load_folder(tmp_path, strict=True)


def test_malformed_csv_names_file_and_line(tmp_path):
    head = "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,local_x(m),local_y(m),v_Vel(m),v_Acc(m)\n"
    (tmp_path / "1.csv").write_text(head + "1,1,3,1000,5.0,10.0,10.0,0\n1,2,3,1100,5.0,x,10.0,0\n")
    with pytest.raises(NgsimCsvError, match=r"1.csv: line 3"):
        read_vehicle(tmp_path / "1.csv")
    (tmp_path / "2.csv").write_text("a,b\n1,2\n")
    with pytest.raises(NgsimCsvError, match="missing column"):
        read_vehicle(tmp_path / "2.csv")
    (tmp_path / "3.csv").write_text(head + "1,1,3,1000,5.0,10.0,10.0,0\n1,2,3,1000,5.0,11.0,10.0,0\n")
    with pytest.raises(NgsimCsvError, match="not strictly increasing"):
        read_vehicle(tmp_path / "3.csv")
