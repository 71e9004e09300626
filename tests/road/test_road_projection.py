"""Frenet projection: round trips on curves, near the ends, warm starts."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from platoonmpc.road import load_road

GRA = load_road("gra_a90").centerline
CIRCLE = load_road("circle").centerline


@settings(max_examples=200, deadline=None)
@given(s=st.floats(0.0, GRA.length), d=st.floats(-20.0, 20.0), warm=st.booleans(),
       miss=st.floats(-5.0, 5.0))
def test_round_trip_on_gra(s, d, warm, miss):
    p = GRA.position(s) + d * GRA.normal(s)
    guess = np.clip(s + miss, 0.0, GRA.length) if warm else None
    f = GRA.project(p, guess)
    assert f.s == pytest.approx(s, abs=1e-6)
    assert f.e_c == pytest.approx(d, abs=1e-6)
    assert f.e_l == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=100, deadline=None)
@given(s=st.floats(0.0, CIRCLE.length, exclude_max=True), d=st.floats(-50.0, 50.0))
def test_round_trip_on_circle_wraps(s, d):
    p = CIRCLE.position(s) + d * CIRCLE.normal(s)
    f = CIRCLE.project(p, s + 3.0)
    ds = (f.s - s + CIRCLE.length / 2) % CIRCLE.length - CIRCLE.length / 2
    assert 0.0 <= f.s < CIRCLE.length
    assert ds == pytest.approx(0.0, abs=1e-6)
    assert f.e_c == pytest.approx(d, abs=1e-6)


def test_beyond_open_ends_clamps_and_lag_carries_offset():
    L = GRA.length
    start = GRA.position(0.0) - 7.0 * GRA.tangent(0.0) + 1.5 * GRA.normal(0.0)
    end = GRA.position(L) + 4.0 * GRA.tangent(L) - 2.0 * GRA.normal(L)
    f = GRA.project(np.array([start, end]))
    assert np.allclose(f.s, [0.0, L])
    assert np.allclose(f.e_l, [-7.0, 4.0], atol=1e-9)
    assert np.allclose(f.e_c, [1.5, -2.0], atol=1e-9)


def test_vectorised_warm_start_and_bad_guess_fallback():
    s = np.linspace(10.0, 2290.0, 20)
    d = np.linspace(-5.0, 5.0, 20)
    p = GRA.position(s) + d[:, None] * GRA.normal(s)
    for guess in (None, s - 2.0, s + 400.0):      # cold, warm, badly wrong guess
        f = GRA.project(p, guess)
        assert f.s.shape == (20,)
        assert np.allclose(f.s, s, atol=1e-6) and np.allclose(f.e_c, d, atol=1e-6)


def test_projection_is_orthogonal_distance_minimum():
    rng = np.random.default_rng(1)
    p = GRA.position(rng.uniform(0, GRA.length, 30)) + rng.uniform(-30, 30, (30, 2))
    f = GRA.project(p)
    dist = np.hypot(f.e_c, f.e_l)
    grid = GRA.position(np.linspace(0, GRA.length, 46001))
    brute = np.min(np.linalg.norm(p[:, None, :] - grid[None], axis=2), axis=1)
    assert np.all(dist <= brute + 1e-9)
    assert np.allclose(dist, brute, atol=1e-3)


@pytest.mark.parametrize("road", [GRA, CIRCLE], ids=["gra_a90", "circle"])
def test_single_point_paths_match_the_vectorised_ones(road):
    """One point (float arithmetic) gives what the same point gives in a batch."""
    rng = np.random.default_rng(3)
    s = rng.uniform(-5.0, road.length + 5.0, 60)
    fr = road.frame(s)
    pts = fr.xy + rng.normal(0.0, 2.0, (60, 1)) * fr.normal
    guess = s + rng.normal(0.0, 3.0, 60)
    batch = road.project(pts, guess)
    for k in range(s.size):
        for one, many in zip(road.project(pts[k][None], guess[k:k + 1]), batch):
            assert one[0] == pytest.approx(many[k], abs=1e-9)
        point = road.project_point(pts[k, 0], pts[k, 1], guess[k])  # the controller's path
        for one, many in zip(point, batch):
            assert one == pytest.approx(many[k], abs=1e-9)
        assert road.heading_point(s[k]) == pytest.approx(fr.heading[k], abs=1e-12)
        for one, many in zip(road.frame(s[k:k + 1]), fr):
            np.testing.assert_allclose(one[0], many[k], rtol=0, atol=1e-12)
        assert road.heading(s[k]) == pytest.approx(fr.heading[k], abs=1e-12)


def test_point_projection_falls_back_to_global_search():
    """A warm start on the wrong side of the loop still finds the nearest point."""
    s_true = 100.0
    p = CIRCLE.position(s_true) + 1.0 * CIRCLE.normal(s_true)
    s, e_c, _ = CIRCLE.project_point(p[0], p[1], s_true + CIRCLE.length / 2, max_iter=2)
    assert s == pytest.approx(s_true, abs=1e-6) and e_c == pytest.approx(1.0, abs=1e-6)
