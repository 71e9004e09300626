"""Lanes, lane references and lane-change references."""

import numpy as np
import pytest

from platoonmpc.errors import ConfigError
from platoonmpc.road import load_road

W = 3.6


def test_lane_offsets_and_borders():
    road = load_road("gra_a90")
    assert [road.lane_offset(i) for i in range(3)] == pytest.approx([-W, 0.0, W])
    with pytest.raises(ConfigError, match="lane 3 does not exist"):
        road.lane_offset(3)
    s = np.linspace(0, road.length, 50)
    pl, pr = road.lane_borders(s, 1)
    assert np.allclose(np.linalg.norm(pl - pr, axis=1), W)
    cl, cr = road.centerline.borders(s)
    assert np.allclose(road.lane_borders(s, 2)[0], cl)
    assert np.allclose(road.lane_borders(s, 0)[1], cr)
    assert np.allclose(road.lane_borders(s, 0)[0], road.lane_borders(s, 1)[1])


@pytest.mark.parametrize("lane", [0, 1])
def test_circle_lane_reference_is_concentric(lane):
    road = load_road("circle")
    ref = road.lane_reference(lane)
    radius = 200.0 - road.lane_offset(lane)      # left (inside) is positive
    assert ref.closed
    assert ref.length == pytest.approx(2 * np.pi * radius, rel=1e-6)
    s = np.linspace(0, ref.length, 997)
    assert np.allclose(ref.curvature(s), 1 / radius, rtol=5e-4)
    assert ref.speed_error < 1e-5
    assert np.allclose(ref.widths(s), W / 2)


def test_gra_lane_reference_follows_the_lane():
    road = load_road("gra_a90")
    for i in range(3):
        ref = road.lane_reference(i)
        s = np.linspace(0, ref.length, 777)
        f = road.centerline.project(ref.position(s))
        assert np.allclose(f.e_c, road.lane_offset(i), atol=1e-6)
        pl, pr = ref.borders(s)
        assert np.allclose(np.linalg.norm(pl - pr, axis=1), W)
    assert road.lane_reference(0) is road.lane_reference(0)        # cached


def fd_curvature_rate(ref, s, h=0.05):
    return (ref.curvature(s + h) - ref.curvature(s - h)) / (2 * h)


@pytest.mark.parametrize("length", [60.0, 120.0])
def test_lane_change_on_straight_matches_quintic_bounds(length):
    road = load_road("straight")
    s0 = 300.0
    ref = road.lane_change_reference(0, 1, s0, length)
    s = np.linspace(s0 - 50, s0 + length + 50, 40001)
    kappa = np.abs(ref.curvature(s))
    assert kappa.max() == pytest.approx(W * 10 / (np.sqrt(3) * length**2), rel=0.02)
    # The spline's curvature is piecewise linear: its rate overshoots the quintic's
    # 60 Δd/ℓ³ slightly where the quintic's third derivative jumps (ends of the manoeuvre).
    rate = np.abs(fd_curvature_rate(ref, s))
    assert 0.8 * 60 * W / length**3 <= rate.max() <= 1.15 * 60 * W / length**3
    # straight lane before, target lane after (lateral position from the carriageway)
    f = road.centerline.project(ref.position(s))
    assert np.allclose(f.e_c[s < s0], road.lane_offset(0), atol=1e-5)
    assert np.allclose(f.e_c[s < s0 - 5.0], road.lane_offset(0), atol=1e-9)
    assert np.allclose(f.e_c[s > s0 + length], road.lane_offset(1), atol=1e-4)
    assert np.allclose(f.e_c[s > s0 + length + 10.0], road.lane_offset(1), atol=1e-9)


def test_lane_change_in_the_curve_is_continuous_and_bounded():
    road = load_road("gra_a90")
    src, dst = road.lane_reference(1), road.lane_reference(2)
    s0, length = 700.0, 120.0
    ref = road.lane_change_reference(1, 2, s0, length)
    # same point for the same s before the manoeuvre (the spline fit is not strictly
    # local: the first offset samples of the manoeuvre move the last metres by < 1e-5)
    s_before = np.linspace(0.0, s0, 701)
    assert np.allclose(ref.position(s_before), src.position(s_before), atol=1e-5)
    assert np.allclose(ref.heading(s_before), src.heading(s_before), atol=1e-5)
    far = s_before < s0 - 10.0
    assert np.allclose(ref.position(s_before[far]), src.position(s_before[far]), atol=1e-7)
    # curvature: lane curvature plus the quintic's contribution, continuous everywhere
    s = np.linspace(0.0, ref.length, 200001)
    lane_k = max(np.abs(src.curvature(src.knots)).max(), np.abs(dst.curvature(dst.knots)).max())
    k = ref.curvature(s)
    assert np.abs(k).max() <= lane_k + 1.05 * W * 10 / (np.sqrt(3) * length**2)
    # a bounded rate everywhere (finite differences over 0.1 m) means no curvature jumps
    rate = np.abs(fd_curvature_rate(ref, s[10:-10]))
    assert rate.max() <= 1.15 * 60 * W / length**3 + 1e-5
    # after the manoeuvre it runs on the target lane
    f = road.centerline.project(ref.position(np.linspace(s0 + length + 10, ref.length, 300)))
    assert np.allclose(f.e_c, road.lane_offset(2), atol=1e-6)


def test_lane_change_corridor_covers_both_lanes_during_the_manoeuvre():
    road = load_road("gra_a90")
    s0, length = 400.0, 100.0
    ref = road.lane_change_reference(1, 0, s0, length)
    end = s0 + length
    s = np.array([s0 - 10.0, s0 + 30.0, s0 + 70.0, end + 10.0])
    pl, pr = ref.borders(s)
    c = road.centerline.project(np.vstack([pl, pr]))
    left, right = c.e_c[:4], c.e_c[4:]
    # borders lie along the reference's normal, tilted by a few degrees mid-manoeuvre
    assert np.allclose(left, [W / 2, W / 2, W / 2, -W / 2], atol=1e-2)
    assert np.allclose(right, [-W / 2, -1.5 * W, -1.5 * W, -1.5 * W], atol=1e-2)


def test_lane_change_arguments_are_checked():
    road = load_road("gra_a90")
    with pytest.raises(ConfigError, match="two different lanes"):
        road.lane_change_reference(1, 1, 100.0, 50.0)
    with pytest.raises(ConfigError, match="does not fit"):
        road.lane_change_reference(1, 2, road.length - 10.0, 50.0)
    with pytest.raises(ConfigError, match="lane 5"):
        road.lane_change_reference(5, 2, 100.0, 50.0)


def test_info_keys():
    info = load_road("gra_a90").info()
    for key in ("length_m", "min_radius_m", "lanes", "lane_width_m", "merge", "curves"):
        assert key in info
    assert info["merge"]["s_start_m"] == 1500.0
    assert 340.0 < info["curves"][0]["min_radius_m"] < 360.0
