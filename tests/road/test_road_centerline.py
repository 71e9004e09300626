"""Centerline geometry against independent computations."""

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.interpolate import CubicSpline

from platoonmpc.road import Centerline, bundled_roads, load_road


def chord_spline(xy, closed):
    """Independent re-implementation of the documented raw fit (chord parameter)."""
    pts = np.vstack([xy, xy[:1]]) if closed else xy
    u = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    return CubicSpline(u, pts, bc_type="periodic" if closed else "not-a-knot")


@pytest.mark.parametrize("name", bundled_roads())
def test_length_matches_quadrature_of_raw_spline(name):
    c = load_road(name).centerline
    spl = chord_spline(c.waypoints, c.closed)
    speed = lambda u: np.hypot(*spl(u, 1))  # noqa: E731
    total = sum(quad(speed, a, b, epsabs=1e-11)[0] for a, b in zip(spl.x[:-1], spl.x[1:]))
    assert c.length == pytest.approx(total, rel=1e-9, abs=1e-6)


def _d1(c, s, h=1e-4):
    return (c.position(s + h) - c.position(s - h)) / (2 * h)


@pytest.mark.parametrize("name", bundled_roads())
def test_unit_speed_along_every_bundled_road(name):
    c = load_road(name).centerline
    s = np.linspace(1e-3, c.length - 1e-3, 40001)
    speed = np.hypot(*_d1(c, s).T)          # finite differences of position
    assert np.max(np.abs(speed - 1.0)) < 1e-4
    assert c.speed_error < 1e-5
    assert np.allclose(np.hypot(*c.tangent(s).T), 1.0)


def test_circle_curvature_is_one_over_radius():
    c = load_road("circle").centerline
    s = np.linspace(0.0, c.length, 5001)
    assert c.length == pytest.approx(2 * np.pi * 200.0, rel=1e-6)
    assert np.allclose(c.curvature(s), 1 / 200.0, rtol=2e-4)
    assert np.allclose(np.hypot(*c.position(s).T), 200.0, atol=1e-4)


@pytest.mark.parametrize("name", bundled_roads())
def test_heading_derivative_is_curvature(name):
    c = load_road(name).centerline
    s = np.linspace(1.0, c.length - 1.0, 3001)
    h = 1e-3
    dphi = (c.heading(s + h) - c.heading(s - h)) / (2 * h)
    assert np.allclose(dphi, c.curvature(s), atol=1e-6)
    t = c.tangent(s)
    raw = np.arctan2(t[:, 1], t[:, 0])
    assert np.allclose(np.angle(np.exp(1j * (c.heading(s) - raw))), 0.0, atol=1e-9)


def test_closed_heading_continuous_across_laps():
    c = load_road("circle").centerline
    L = c.length
    phi = c.heading(np.array([L - 1e-6, L + 1e-6, 2 * L + 5.0]))
    assert phi[1] - phi[0] == pytest.approx(0.0, abs=1e-6)
    assert phi[2] - c.heading(5.0) == pytest.approx(4 * np.pi, abs=1e-9)
    assert np.allclose(c.position(L + 5.0), c.position(5.0))


def test_frame_consistent_with_single_methods():
    road = load_road("gra_a90")
    c = road.centerline
    s = np.linspace(600.0, 1400.0, 21)
    f = c.frame(s)
    assert np.allclose(f.xy, c.position(s))
    assert np.allclose(f.tangent, c.tangent(s))
    assert np.allclose(f.normal, c.normal(s))
    assert np.allclose(f.heading, c.heading(s))
    assert np.allclose(f.kappa, c.curvature(s))
    half = 0.5 * road.lanes * road.lane_width
    assert np.allclose(f.p_left, f.xy + half * f.normal)
    assert np.allclose(f.p_right, f.xy - half * f.normal)
    assert np.allclose(np.einsum("ij,ij->i", f.tangent, f.normal), 0.0)
    cross = f.tangent[:, 0] * f.normal[:, 1] - f.tangent[:, 1] * f.normal[:, 0]
    assert np.allclose(cross, 1.0)   # the normal points left
    pl, pr = c.borders(s)
    assert np.allclose(pl, f.p_left) and np.allclose(pr, f.p_right)


def test_scalar_and_shaped_inputs():
    c = load_road("straight").centerline
    assert c.position(10.0).shape == (2,)
    assert c.heading(10.0).shape == ()
    assert c.frame(np.zeros((3, 4))).xy.shape == (3, 4, 2)
    assert np.allclose(c.position(-5.0), c.position(0.0))          # open: clamped
    assert np.allclose(c.position(c.length + 5.0), c.position(c.length))


def test_left_turn_has_positive_curvature():
    t = np.linspace(0, np.pi / 2, 50)
    c = Centerline(np.column_stack([100 * np.sin(t), 100 - 100 * np.cos(t)]))
    assert np.all(c.curvature(np.linspace(5, c.length - 5, 20)) > 0)
    assert c.heading(c.length) - c.heading(0.0) == pytest.approx(np.pi / 2, abs=1e-4)


def test_errors_definition_and_jacobian_vs_finite_differences():
    c = load_road("gra_a90").centerline
    rng = np.random.default_rng(0)
    s = rng.uniform(500, 1500, 50)
    xy = c.position(s + rng.uniform(-3, 3, 50)) + rng.uniform(-4, 4, (50, 2))
    e_c, e_l = c.errors(xy, s)
    diff = xy - c.position(s)
    assert np.allclose(e_c, np.einsum("ij,ij->i", c.normal(s), diff))
    assert np.allclose(e_l, np.einsum("ij,ij->i", c.tangent(s), diff))
    jac = c.error_jacobian(xy, s)
    assert jac.shape == (50, 2, 3)
    h = 1e-5
    for k in range(2):
        dxy = np.zeros(2)
        dxy[k] = h
        num = (np.stack(c.errors(xy + dxy, s)) - np.stack(c.errors(xy - dxy, s))) / (2 * h)
        assert np.allclose(jac[:, :, k], num.T, atol=1e-7)
    num = (np.stack(c.errors(xy, s + h)) - np.stack(c.errors(xy, s - h))) / (2 * h)
    assert np.allclose(jac[:, :, 2], num.T, atol=1e-6)


def test_waypoint_validation():
    with pytest.raises(ValueError):
        Centerline([[0, 0], [1, 0], [2, 0]])
    with pytest.raises(ValueError):
        Centerline([[0, 0], [1, 0], [1, 0], [2, 0], [3, 0]])


@pytest.mark.parametrize("kind", ["open", "closed", "lane change"])
def test_compiled_frame_equals_the_numpy_frame(kind, monkeypatch):
    """The registered-size (controller) path of frame() gives the NumPy path's values."""
    from platoonmpc.road import centerline as cm, load_road
    if kind == "open":
        ref = load_road("gra_a90").lane_reference(1)
    elif kind == "closed":
        ref = load_road("circle").lane_reference(0)
    else:  # corridor widths are functions of s
        ref = load_road("gra_a90").lane_change_reference(0, 1, 400.0, 150.0)
    s = np.linspace(-10.0, ref.length + 40.0, 23)  # beyond both ends (clamped / wrapped)
    monkeypatch.setattr(cm, "_FRAME_FNS", {})
    numpy_frame = ref.frame(s)
    cm.register_frame_size(s.size)
    fast = ref.frame(s)
    again = ref.frame(s + 1.0)  # a new call does not overwrite the earlier frame
    for name, a, b in zip(numpy_frame._fields, numpy_frame, fast):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12, err_msg=name)
    assert not np.allclose(again.xy, fast.xy)
