"""Road files: bundled roads and every malformed-file case."""

import numpy as np
import pytest

from platoonmpc.errors import RoadFileError, UnknownNameError
from platoonmpc.road import bundled_roads, load_road, read_road_file

GOOD = "# lanes: 2\n# lane_width: 3.5\nx,y\n0,0\n10,0\n20,1\n30,3\n40,6\n"


def write(tmp_path, text, name="r.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_bundled_roads_are_listed_and_shaped_as_documented():
    assert bundled_roads() == ["circle", "gra_a90", "straight"]
    gra = load_road("gra_a90")
    info = gra.info()
    assert info["length_m"] >= 2000.0
    assert gra.lanes == 3 and gra.lane_width == 3.6
    assert 250.0 <= info["min_radius_m"] <= 500.0
    assert gra.merge is not None and gra.merge.side == "right"
    assert gra.merge.branch_xy.shape[1] == 2
    # the curve comes before the merge area
    assert info["curves"][0]["s_end_m"] < gra.merge.s_start < gra.merge.s_end < gra.length
    assert load_road("circle").centerline.closed
    assert load_road("straight").info()["min_radius_m"] is None


def test_good_file_and_metadata(tmp_path):
    road = load_road(str(write(tmp_path, GOOD)))
    assert road.name == "r" and road.lanes == 2 and road.lane_width == 3.5
    assert not road.centerline.closed
    assert np.allclose(road.centerline.waypoints[1], [10, 0])


def test_columns_in_any_order_and_closed_repeat_dropped(tmp_path):
    phi = np.linspace(0, 2 * np.pi, 13)
    rows = "\n".join(f"{50 * np.sin(a):.9f},{50 * np.cos(a):.9f}" for a in phi)
    road = read_road_file(write(tmp_path, "# closed: true\nY,X\n" + rows + "\n"))
    assert road.centerline.closed and len(road.centerline.waypoints) == 12
    assert road.centerline.length == pytest.approx(2 * np.pi * 50, rel=1e-3)


def test_unknown_name():
    with pytest.raises(UnknownNameError, match="unknown road 'nope'"):
        load_road("nope")


BAD = {
    "too_few": ("x,y\n0,0\n1,0\n2,0\n", r"too few waypoints: 3"),
    "nan": ("x,y\n0,0\n1,0\nnan,1\n3,0\n4,0\n", r"line 4: value is not finite"),
    "text": ("x,y\n0,0\n1,0\n2,abc\n3,0\n4,0\n", r"line 4: non-numeric value 'abc'"),
    "dup": ("x,y\n0,0\n1,0\n1,0\n3,0\n4,0\n", r"line 4: duplicate consecutive point "
                                              r"\(same as line 3\)"),
    "cross": ("x,y\n0,0\n10,0\n10,10\n5,-5\n5,-10\n", r"line 5: the centre line crosses"),
    "missing_col": ("x,z\n0,0\n1,0\n2,0\n3,0\n", r"line 1: unexpected column 'z'"),
    "one_col": ("x\n0\n1\n2\n3\n", r"line 1: missing column 'y'"),
    "no_header": ("0,0\n1,0\n2,0\n3,0\n", r"line 1: unexpected column '0' \(the header"),
    "extra_value": ("x,y\n0,0\n1,0,5\n2,0\n3,0\n", r"line 3: expected 2 values"),
    "bad_lanes": ("# lanes: two\nx,y\n0,0\n1,0\n2,0\n3,0\n", r"line 1: lanes must be an"),
    "bad_width": ("# lane_width: -1\nx,y\n0,0\n1,0\n2,0\n3,0\n", r"line 1: lane_width must"),
    "typo_key": ("# lane: 3\nx,y\n0,0\n1,0\n2,0\n3,0\n", r"line 1: unknown metadata key"),
    "empty": ("# lanes: 3\n", r"no header line"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_malformed_files_raise_one_clear_error(tmp_path, case):
    text, pattern = BAD[case]
    with pytest.raises(RoadFileError, match=pattern) as err:
        load_road(str(write(tmp_path, text)))
    assert "\n" not in str(err.value) and "r.csv" in str(err.value)


def test_missing_file_and_bad_sidecar(tmp_path):
    with pytest.raises(RoadFileError, match="not found"):
        read_road_file(tmp_path / "absent.csv")
    write(tmp_path, GOOD)
    write(tmp_path, '{"merge": {"side": "up"}}', "r.json")
    with pytest.raises(RoadFileError, match=r"r.json: RoadSidecar.merge.side"):
        read_road_file(tmp_path / "r.csv")
    write(tmp_path, '{"merge": ', "r.json")
    with pytest.raises(RoadFileError, match=r"r.json: line 1: not valid JSON"):
        read_road_file(tmp_path / "r.csv")
