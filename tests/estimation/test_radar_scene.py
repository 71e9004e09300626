"""The scene form of the radar (:func:`scene_returns`, array-valued first stage) against
the per-car :meth:`Radar.measure` on the same scenes: the same returns, draw for draw."""

from __future__ import annotations

import math

import numpy as np
import pytest

from platoonmpc.estimation.radar import (SCENE_ARRAY_MIN_CARS, Radar, RadarConfig, Target,
                                         _scene_returns_arrays, scene_returns)


def _scene(rng, n, spread):
    """``n`` cars on a gently curved line, ``spread`` m apart on average, with lateral
    offsets, heading errors and speeds that put some beside, behind, across the cone
    edges, beyond reach and overlapping."""
    s = np.sort(rng.uniform(0.0, spread * n, n))
    kappa = rng.uniform(-1 / 300, 1 / 300)
    states, bodies = [], []
    for si in s:
        th = kappa * si
        lat = rng.choice([0.0, rng.normal(0.0, 1.5), rng.normal(0.0, 4.0)])
        x = math.sin(th) / kappa if kappa else si
        y = (1 - math.cos(th)) / kappa if kappa else 0.0
        x -= lat * math.sin(th)
        y += lat * math.cos(th)
        states.append(np.array([x, y, th + rng.normal(0, 0.05), rng.uniform(0, 40),
                                rng.normal(0, 0.3), rng.normal(0, 0.05)]))
        bodies.append((rng.uniform(3.5, 12.0), rng.uniform(1.6, 2.6)))
    return states, bodies


@pytest.mark.parametrize("form", [scene_returns, _scene_returns_arrays])
@pytest.mark.parametrize("cfg", [RadarConfig(), RadarConfig(near_range_m=0.0),
                                 RadarConfig(range_max_m=60.0, dropout_prob=0.3)])
def test_scene_returns_equal_the_per_car_measure(cfg, form):
    """Both forms (the dispatch, which loops below SCENE_ARRAY_MIN_CARS cars, and the
    array form at every size) on 2 to 29 cars."""
    rng = np.random.default_rng(7)
    checked = hits = 0
    for trial in range(60):
        n = int(rng.integers(2, 30))
        states, bodies = _scene(rng, n, float(rng.choice([3.0, 8.0, 20.0, 60.0])))
        has = [bool(rng.random() < 0.8) for _ in range(n)]
        mk = [[Radar(cfg, seed=1000 * trial + i, ego_length_m=bodies[i][0]) if has[i] else None
               for i in range(n)] for _ in range(2)]
        for step in range(3):  # several calls: the noise streams stay in step
            got = form(mk[0], states, bodies)
            for i in range(n):
                r = mk[1][i]
                want = None if r is None else r.measure(
                    states[i], [Target(states[j], *bodies[j]) for j in range(n) if j != i])
                assert got[i] == want, (trial, step, i)
                checked += r is not None
                hits += want is not None
            states = [st + np.array([0.1 * st[3], 0.0, 0.0, 0.0, 0.0, 0.0]) for st in states]
        for a, b in zip(*mk):
            if a is not None:
                assert (a.calls, a.detections, a.dropouts) == (b.calls, b.detections, b.dropouts)
    assert checked > 1000 and 0.1 * checked < hits < checked  # both kinds of outcome seen


def test_scene_returns_without_radars():
    st = [np.zeros(6), np.array([20.0, 0, 0, 10.0, 0, 0])]
    assert scene_returns([None, None], st, [(4.5, 1.8)] * 2) == [None, None]
    assert _scene_returns_arrays([None, None], st, [(4.5, 1.8)] * 2) == [None, None]
    assert 2 < SCENE_ARRAY_MIN_CARS < 29  # both forms are reached by the test above
