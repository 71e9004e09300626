"""Configuration validation: errors name the field and the allowed range."""

import json

import pytest

from platoonmpc import config
from platoonmpc.errors import ConfigError
from platoonmpc.vehicle import PAPER_CAR, VehicleParams


def test_paper_car_matches_paper_body():
    # Section IV: 4.75 x 1.8 x 1.4 m, 1300 kg, wheelbase 2.8 m.
    assert (PAPER_CAR.length_m, PAPER_CAR.width_m, PAPER_CAR.height_m) == (4.75, 1.8, 1.4)
    assert PAPER_CAR.m == 1300.0
    assert PAPER_CAR.wheelbase_m == pytest.approx(2.8)
    # m l_f l_r ≈ I_z (dynamic index ≈ 1) within 5 %.
    assert PAPER_CAR.m * PAPER_CAR.lf * PAPER_CAR.lr == pytest.approx(PAPER_CAR.Iz, rel=0.05)


def test_out_of_range_value_names_field():
    with pytest.raises(ConfigError, match=r"VehicleParams\.Cf.*greater than 1000"):
        config.build(VehicleParams, {"Cf": -5})


def test_unknown_key_rejected():
    with pytest.raises(ConfigError, match=r"VehicleParams\.mass"):
        config.build(VehicleParams, {"mass": 1200})


def test_frozen_and_replace():
    with pytest.raises(Exception):
        PAPER_CAR.m = 1000  # type: ignore[misc]
    heavier = PAPER_CAR.replace(m=1500.0)
    assert heavier.m == 1500.0 and PAPER_CAR.m == 1300.0
    with pytest.raises(ConfigError, match="D_min"):
        PAPER_CAR.replace(D_min=0.0, D_max=0.0)


def test_load_file_errors(tmp_path):
    bad = tmp_path / "car.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        config.load(VehicleParams, bad)
    with pytest.raises(ConfigError, match="not found"):
        config.load(VehicleParams, tmp_path / "missing.json")
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"m": 1400.0}))
    assert config.load(VehicleParams, good).m == 1400.0
