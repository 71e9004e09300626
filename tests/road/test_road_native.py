"""The road's native kernels give the NumPy paths' numbers bit for bit (road/_native.py)."""

import numpy as np
import pytest

from platoonmpc.road import _native
from platoonmpc.road.centerline import Centerline, register_frame_size

N = 21
register_frame_size(N)
_ANG = np.linspace(0, 2 * np.pi, 120, endpoint=False)
OPEN = Centerline(np.c_[np.linspace(0, 2000, 80), 60 * np.sin(np.linspace(0, 9, 80))],
                  left_width=1.9, right_width=1.6)
CLOSED = Centerline(np.c_[300 * np.cos(_ANG), 200 * np.sin(_ANG)], closed=True,
                    left_width=2.0, right_width=1.5)


def numpy_path(c, name, *args):
    """``c.name(*args)`` with the kernels switched off (project_near: a fifth argument is
    its ``frame``)."""
    c._kernels = lambda n: None
    try:
        if name == "project_near" and len(args) == 3:
            return c.project_near(*args[:2], frame=args[2])
        return getattr(c, name)(*args)
    finally:
        del c._kernels


def same(a, b):
    return all(np.array_equal(x, y, equal_nan=True) and np.array_equal(np.signbit(x), np.signbit(y))
               for x, y in zip(a, b))


@pytest.fixture(autouse=True)
def need_kernels():
    if OPEN._kernels(N) is None:
        pytest.skip("no C compiler: the NumPy paths only")


@pytest.mark.parametrize("road", [OPEN, CLOSED], ids=["open", "closed"])
def test_frame_and_projection_equal_the_numpy_paths(road):
    rng = np.random.default_rng(3)
    L = road.length
    for trial in range(300):
        s = np.sort(rng.uniform(-40, L + 40, N))  # also beyond an open road's ends
        if trial % 5 == 0:
            s[rng.integers(N)] = -0.0
        assert same(road.frame(s), numpy_path(road, "frame", s))
        s0 = rng.uniform(0, L - 60) + np.arange(N) * rng.uniform(0, 2.5)
        fr = numpy_path(road, "frame", s0)
        pts = fr.xy + fr.normal * rng.normal(0, 1.5, (N, 1))
        guess = s0 + rng.normal(0, (0.001, 0.05, 1.0, 8.0, 30.0)[trial % 5], N)  # some fail
        (f_a, g_a), (f_b, g_b) = road.project_near(pts, guess), \
            numpy_path(road, "project_near", pts, guess)
        assert same(f_a, f_b) and same(g_a, g_b)


def test_resample_equals_np_interp():
    rng = np.random.default_rng(4)
    nodes = np.arange(N, dtype=float)
    for trial in range(300):
        u = rng.uniform(-1.0, N + 4.0, N)
        u[:3] = (0.0, N - 1.0, float(rng.integers(N)))   # exactly on nodes, the last one
        beyond = np.maximum(u - (N - 1), 0.0) * 0.1
        tail = (0.5 * beyond) ** 2
        s = np.cumsum(rng.uniform(0, 3, N)) * (1 if trial % 3 else -1)
        var, e_c = rng.uniform(0, 4, N) * (trial % 2), rng.normal(0, 1, N)
        if trial % 7 == 0:
            s[rng.integers(N)] = np.nan
        got = _native.resample(u, beyond, tail, nodes, s, var, e_c, 0.1)
        v_last = max((s[-1] - s[-2]) / 0.1, 0.0)
        want = (np.interp(u, nodes, s) + v_last * beyond,
                np.sqrt(np.interp(u, nodes, var) + tail), np.interp(u, nodes, e_c))
        assert same(got, want)


def _points_and_guesses(road, seed: int, n: int = 2000):
    """Points up to ≈ 10 m beside the path (also beyond its ends) with guesses of their
    progress from exact to 200 m off."""
    rng = np.random.default_rng(seed)
    for trial in range(n):
        s0 = rng.uniform(-20, road.length + 20)
        fr = numpy_path(road, "frame", np.array([s0]))
        x, y = fr.xy[0] + fr.normal[0] * rng.normal(0, 3.0)
        yield x, y, s0 + rng.normal(0, (0.0, 0.01, 1.0, 15.0, 200.0)[trial % 5])


@pytest.mark.parametrize("road", [OPEN, CLOSED], ids=["open", "closed"])
def test_point_projection_equals_the_float_path(road):
    for x, y, guess in _points_and_guesses(road, seed=6):
        got = road.project_point(x, y, guess)
        want = numpy_path(road, "project_point", x, y, guess)
        assert np.array_equal(np.array(got), np.array(want))
        assert np.array_equal(np.signbit(got), np.signbit(want))


@pytest.mark.parametrize("road", [OPEN, CLOSED], ids=["open", "closed"])
def test_frame_columns_are_s_xy_heading_kappa_borders(road):
    """PathFrame.columns(): a view of the table of a compiled frame, the same numbers as
    stacking the fields (kernels, CasADi's buffers, NumPy with another size); a frame
    whose fields were replaced stacks its own fields."""
    s = np.linspace(10.0, 200.0, N)
    frames = [road.frame(s), numpy_path(road, "frame", s), road.frame(s[:-1])]
    for f in frames:
        ref = np.column_stack([f.s, f.xy, f.heading, f.kappa, f.p_left, f.p_right])
        assert np.array_equal(f.columns(), ref)
    assert np.shares_memory(frames[0].columns(), frames[0].s)
    moved = frames[0]._replace(s=frames[0].s + 1.0)
    assert np.array_equal(moved.columns()[:, 0], frames[0].s + 1.0)
    assert np.array_equal(moved.columns()[:, 1:], frames[0].columns()[:, 1:])


@pytest.mark.parametrize("road", [OPEN, CLOSED], ids=["open", "closed"])
def test_heading_point_equals_the_float_path(road):
    """Beyond an open road's ends, laps of a closed one, signed zeros; a NaN raises on both
    paths (the kernel declines, Python's int() raises)."""
    rng = np.random.default_rng(8)
    L = road.length
    for trial in range(2000):
        s = [rng.uniform(-50, L + 50), rng.uniform(-5 * L, 5 * L), -0.0, 0.0, L][trial % 5]
        got, want = road.heading_point(s), numpy_path(road, "heading_point", s)
        assert np.array_equal(got, want) and np.signbit(got) == np.signbit(want)
    assert road._kernels(N).heading_point(float("nan")) is None
    with pytest.raises(ValueError):
        road.heading_point(float("nan"))


@pytest.mark.parametrize("road", [OPEN, CLOSED], ids=["open", "closed"])
def test_project_near_without_frame_and_with_strided_arrays(road):
    """``frame=False``: the same projection, no frame (kernels and NumPy path); plan points
    or guesses that are not contiguous float64 go the copying way, with the same numbers."""
    rng = np.random.default_rng(9)
    for trial in range(100):
        s0 = rng.uniform(0, road.length - 60) + np.arange(N) * rng.uniform(0, 2.5)
        fr = numpy_path(road, "frame", s0)
        pts = fr.xy + fr.normal * rng.normal(0, 1.5, (N, 1))
        guess = s0 + rng.normal(0, (0.001, 0.05, 1.0, 8.0, 30.0)[trial % 5], N)
        f_a, g_a = road.project_near(pts, guess)
        f_b, g_b = road.project_near(pts, guess, frame=False)
        f_c, g_c = numpy_path(road, "project_near", pts, guess)
        f_d, g_d = road.project_near(np.asfortranarray(pts), np.repeat(guess, 2)[::2])
        assert g_b is None and same(f_a, f_b) and same(f_a, f_c) and same(f_a, f_d)
        assert same(g_a, g_c) and same(g_a, g_d)
        f_e, g_e = numpy_path(road, "project_near", pts, guess, False)
        assert g_e is None and same(f_a, f_e)


def test_resample_strided_and_ctypes_paths_agree():
    """The extension's call on the arrays in place, the ctypes call on copies (strided
    inputs, or no extension module): the same bits."""
    rng = np.random.default_rng(5)
    nodes = np.arange(N, dtype=float)
    for trial in range(200):
        u = rng.uniform(-1.0, N + 4.0, N)
        beyond = np.maximum(u - (N - 1), 0.0) * 0.1
        tail = (0.5 * beyond) ** 2
        s = np.cumsum(rng.uniform(0, 3, N))
        var, e_c = rng.uniform(0, 4, N) * (trial % 2), rng.normal(0, 1, N)
        if trial % 9 == 0:
            var[rng.integers(N)] = np.inf
        got = _native.resample(u, beyond, tail, nodes, s, var, e_c, 0.1)
        strided = np.repeat(e_c, 2)[::2]
        assert not strided.flags.c_contiguous
        assert same(got, _native.resample(u, beyond, tail, nodes, s, var, strided, 0.1))
        saved = list(_native._RESAMPLE_CALL)
        _native._RESAMPLE_CALL[:] = []
        try:
            assert same(got, _native.resample(u, beyond, tail, nodes, s, var, e_c, 0.1))
        finally:
            _native._RESAMPLE_CALL[:] = saved


@pytest.mark.parametrize("road", [OPEN, CLOSED], ids=["open", "closed"])
def test_project_point_heading_is_project_point_then_heading_point(road):
    """One call (open path) or two (closed, or no kernels): the same four floats, bit for
    bit, as project_point and heading_point at its s on the float path."""
    for x, y, guess in _points_and_guesses(road, seed=7):
        got = road.project_point_heading(x, y, guess)
        s, e_c, e_l = numpy_path(road, "project_point", x, y, guess)
        want = (s, e_c, e_l, numpy_path(road, "heading_point", s))
        assert np.array_equal(np.array(got), np.array(want))
        assert np.array_equal(np.signbit(got), np.signbit(want))
        assert np.array_equal(np.array(numpy_path(road, "project_point_heading", x, y, guess)),
                              np.array(want))
    with pytest.raises(ValueError):
        road.project_point_heading(float("nan"), 0.0, 10.0)
