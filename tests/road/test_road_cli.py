"""`platoonmpc roads` and `platoonmpc road info|show`."""

import json

import pytest

from platoonmpc.cli import main


def test_roads_lists_bundled_roads(capsys):
    assert main(["roads"]) == 0
    out = capsys.readouterr().out
    assert "gra_a90" in out and "2300.0 m" in out and "circle" in out


def test_info_json(capsys):
    assert main(["road", "info", "gra_a90", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {"length_m", "min_radius_m", "lanes", "lane_width_m"} <= set(info)
    assert info["lanes"] == 3 and info["lane_width_m"] == 3.6


def test_info_text_and_csv_path(tmp_path, capsys):
    path = tmp_path / "mine.csv"
    path.write_text("x,y\n0,0\n10,0\n20,0\n30,0\n")
    assert main(["road", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "mine" in out and "straight" in out


def test_show_writes_png_atomically(tmp_path, capsys):
    out = tmp_path / "gra.png"
    assert main(["road", "show", "gra_a90", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["gra.png"]


def test_errors_are_one_line_and_exit_2(tmp_path, capsys):
    assert main(["road", "info", "no_such_road"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown road 'no_such_road'" in err
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n0,0\n1,0\n")
    assert main(["road", "info", str(bad)]) == 2
    assert "too few waypoints" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["road", "show", "gra_a90", "--out", str(tmp_path / "x.jpg")])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(["road"])
    assert exc.value.code == 2
