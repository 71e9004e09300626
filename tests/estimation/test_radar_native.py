"""The radar's scene kernel (estimation/_native.py) against the Python path, bit for bit:
every radar's true return on random scenes (overlapping bodies, κ = 0, cars behind, beyond
reach, on the cone edges, tied)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from platoonmpc.estimation import _native
from platoonmpc.estimation.radar import Radar, RadarConfig, Target, scene_returns


@pytest.fixture(autouse=True)
def need_kernel():
    if _native.kernel() is None:
        pytest.skip("no scene kernel (no compiler, no Python headers, not CPython)")


def bits(x):
    return None if x is None else tuple(struct.pack("<d", v) for v in x)


def python_path(radars, states, bodies):
    return [None if r is None else r.true_return(
        [float(v) for v in states[i]],
        [Target([float(v) for v in states[j]], *bodies[j]) for j in range(len(states)) if j != i])
        for i, r in enumerate(radars)]


def _scene(rng, n, kind):
    spread = rng.choice([0.5, 3.0, 8.0, 25.0, 80.0])
    x = np.sort(rng.uniform(0.0, spread * n, n)) if kind != "tie" else np.zeros(n)
    states, bodies = [], []
    for i in range(n):
        st = np.array([x[i], rng.choice([0.0, rng.normal(0, 1.0), rng.normal(0, 5.0)]),
                       rng.choice([0.0, -0.0, rng.normal(0, 0.1), rng.uniform(-math.pi, math.pi)]),
                       rng.choice([0.0, rng.uniform(-3, 3), rng.uniform(0, 40)]),
                       rng.choice([0.0, rng.normal(0, 0.5)]),
                       rng.choice([0.0, -0.0, rng.normal(0, 0.05), rng.normal(0, 1.0)])])
        body = (float(rng.choice([4.75, rng.uniform(0.5, 14.0)])),
                float(rng.choice([1.8, rng.uniform(0.3, 3.0)])))
        if kind == "tie" and i % 2:  # a duplicate of the car before: equal bounds and ranges
            st, body = states[-1].copy(), bodies[-1]
        if kind == "edge":  # on a cone's edge or its range limit, seen from car 0
            a = math.radians(rng.choice([9.0, 45.0, -9.0, -45.0]))
            r = rng.choice([30.0, 150.0, rng.uniform(1, 160)])
            st[:3] = [r * math.cos(a), r * math.sin(a), 0.0]
        states.append(st)
        bodies.append(body)
    if kind == "overlap" and n > 1:
        states[1][:3] = states[0][:3] + rng.normal(0, 0.5, 3)
    return states, bodies


CFGS = [RadarConfig(), RadarConfig(near_range_m=0.0), RadarConfig(range_max_m=60.0),
        RadarConfig(fov_half_angle_deg=30.0, near_fov_half_angle_deg=80.0, path_half_width_m=4.0,
                    course_min_speed_mps=0.5)]


@pytest.mark.parametrize("kind", ["random", "tie", "edge", "overlap"])
def test_true_returns_equal_the_python_path(kind):
    rng = np.random.default_rng(["random", "tie", "edge", "overlap"].index(kind))
    hits = 0
    for trial in range(400):
        n = int(rng.integers(1, 14))
        states, bodies = _scene(rng, n, kind)
        cfg = CFGS[trial % len(CFGS)]
        radars = [Radar(cfg, ego_length_m=bodies[i][0]) if rng.random() < 0.9 else None
                  for i in range(n)]
        got = _native.true_returns(states, bodies, [None if r is None else r._geometry
                                                    for r in radars])
        want = python_path(radars, states, bodies)
        assert [bits(g) for g in got] == [bits(w) for w in want], (kind, trial)
        hits += sum(w is not None for w in want)
    assert hits > 100


def test_scene_returns_equal_without_the_kernel(monkeypatch):
    """scene_returns with the kernel and on its Python paths: the same, draw for draw."""
    rng = np.random.default_rng(5)
    for trial in range(40):
        n = int(rng.integers(2, 20))
        states, bodies = _scene(rng, n, "random")
        cfg = RadarConfig(dropout_prob=0.2)
        mk = [[Radar(cfg, seed=i) for i in range(n)] for _ in range(2)]
        got = [scene_returns(mk[0], states, bodies) for _ in range(3)]
        with monkeypatch.context() as m:
            m.setattr(_native, "true_returns", lambda *a: None)
            want = [scene_returns(mk[1], states, bodies) for _ in range(3)]
        assert got == want
        for a, b in zip(*mk):
            assert (a.calls, a.detections, a.dropouts) == (b.calls, b.detections, b.dropouts)


def test_scenes_it_does_not_take_are_left_to_python():
    geo = [Radar(RadarConfig())._geometry] * 2
    body = [(4.75, 1.8)] * 2
    ok = [np.zeros(6), np.array([20.0, 0, 0, 0, 0, 0])]
    assert _native.true_returns(ok, body, geo)[0] is not None
    assert _native.true_returns([[0.0] * 6, [20.0, 0, 0, 0, 0, 0]], body, geo)[0] is not None
    for bad in ([np.zeros(5), ok[1]], [ok[0], np.array([math.nan, 0, 0, 0, 0, 0])],
                [ok[0], np.array([1e200, 0, 0, 0, 0, 0])], [ok[0], ["a"] * 6]):
        assert _native.true_returns(bad, body, geo) is None
    assert _native.true_returns(ok, [(4.75, math.inf)] * 2, geo) is None
    assert _native.true_returns(ok, body, [(1.0, 2.0)] * 2) is None
    # ... and the Python path then says why, as without the kernel
    with pytest.raises(ValueError):
        scene_returns([Radar(RadarConfig()), None], [np.zeros(5), ok[1]], body)


def test_long_platoon_equals_the_python_path():
    """Many cars beyond reach (the kernel's early rejection) and beside the platoon."""
    rng = np.random.default_rng(8)
    for trial in range(6):
        n = 120
        states, bodies = [], []
        for i in range(n):
            lane = rng.choice([0.0, 0.0, 3.5, -3.5])
            states.append(np.array([12.0 * (n - i) + rng.normal(0, 2.0), lane + rng.normal(0, .3),
                                    rng.normal(0, 0.02), rng.uniform(15, 30), 0.0,
                                    rng.normal(0, 0.01)]))
            bodies.append((float(rng.uniform(4, 12)), 1.8))
        radars = [Radar(CFGS[trial % len(CFGS)], ego_length_m=bodies[i][0]) for i in range(n)]
        got = _native.true_returns(states, bodies, [r._geometry for r in radars])
        want = python_path(radars, states, bodies)
        assert [bits(g) for g in got] == [bits(w) for w in want]
        assert sum(w is not None for w in want) > n // 2
