"""PredecessorEstimator.predict_horizon's native expressions give NumPy's numbers bit for
bit (random filter states, the braking preview, ties of the hold time with the nodes,
non-finite states and negative variances, which the NumPy path takes)."""

import numpy as np
import pytest

from platoonmpc.estimation import predecessor as pe
from platoonmpc.estimation.predecessor import PredecessorConfig, PredecessorEstimator
from platoonmpc.estimation.radar import RadarConfig


def _numpy_path(est, n, Ts):
    saved = list(pe._CALLS)
    pe._CALLS[:] = [None]
    try:
        return est.predict_horizon(n, Ts)
    finally:
        pe._CALLS[:] = saved


def test_predict_horizon_equals_the_numpy_path():
    if pe._horizon_calls() is None:
        pytest.skip("no compiler or Python headers: the NumPy path only")
    rng = np.random.default_rng(12)
    for preview in (True, False):
        est = PredecessorEstimator(PredecessorConfig(braking_preview=preview), RadarConfig())
        est._start(0.0, 30.0, 20.0)
        for trial in range(1500):
            est._s, est._v = rng.uniform(-50, 500), rng.choice([rng.uniform(-1, 40), 0.0])
            est.decel_ = rng.choice([rng.uniform(-9, 2), 0.0, -est.cfg.decel_deadband_mps2])
            est._a, est._b, est._c = rng.uniform(0, 2), rng.normal(0, 0.3), rng.uniform(0, 1)
            if trial % 50 == 0:  # a tie: the braking ends on a node
                est.decel_ = -est._v / 0.3 - est.cfg.decel_deadband_mps2
            if trial % 97 == 0:  # (a NaN s is no track)
                est._s = rng.choice([np.inf, -np.inf])
            if trial % 83 == 0:
                est._v = np.nan
            if trial % 89 == 0:
                est._a = -5.0  # a negative variance: NaN σ with NumPy's warning
            n, Ts = int(rng.choice([21, 1, 2, 7])), float(rng.choice([0.1, 0.05, 0.25]))
            with np.errstate(invalid="ignore"):
                want = _numpy_path(est, n, Ts)
                got = est.predict_horizon(n, Ts)
            for g, w in zip(got, want):
                assert g.shape == w.shape
                assert np.array_equal(g, w, equal_nan=True)
                assert np.array_equal(np.signbit(g), np.signbit(w))
