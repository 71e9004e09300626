"""Each plausibility check on crafted messages."""

import numpy as np
import pytest

from platoonmpc.comm.message import Regime, V2VMessage
from platoonmpc.comm.plausibility import PlausibilityChecker, PlausibilityConfig
from platoonmpc.config import build
from platoonmpc.errors import ConfigError


def _msg(t=0.0, v=20.0, x0=0.0, accel=0.0, seq=0, n=21, dt=0.1, length=4.75):
    tt = np.arange(n) * dt
    x = x0 + v * tt + 0.5 * accel * tt**2
    return V2VMessage(sender=2, seq=seq, t_send=t, dt=dt, length_m=length, width_m=1.8,
                      regime=Regime.OPERATIONAL, xy=np.c_[x, np.zeros(n)],
                      cov=np.zeros((n, 2, 2)))


def test_a_consistent_stream_passes():
    chk = PlausibilityChecker(PlausibilityConfig())
    for k in range(30):  # braking at 8 m/s² from 30 m/s: hard but possible
        m = _msg(t=0.1 * k, v=30 - 0.8 * k, x0=30 * 0.1 * k - 0.4 * 0.01 * k * k, accel=-8,
                 seq=k)
        assert chk.check(m) is None, k
        chk.remember(m)


@pytest.mark.parametrize("kwargs,word", [({"v": 90.0}, "speed"), ({"v": 5.0, "accel": 30.0}, "acceleration"),
                                         ({"length": 60.0}, "body")])
def test_physics_violations_are_named(kwargs, word):
    why = PlausibilityChecker(PlausibilityConfig()).check(_msg(**kwargs))
    assert why is not None and why.startswith(word)


def test_position_jump_against_the_senders_last_plan():
    chk = PlausibilityChecker(PlausibilityConfig(jump_max_m=3.0))
    first = _msg()
    chk.remember(first)
    assert chk.check(_msg(t=0.1, x0=2.0 + 2.5)) is None       # 2.5 m off: inside 3 m
    why = chk.check(_msg(t=0.1, x0=2.0 + 10.0))                # spoofed 10 m ahead
    assert why is not None and why.startswith("position")
    # beyond the last plan's horizon there is nothing to compare with
    assert chk.check(_msg(t=2.5, x0=1000.0)) is None
    chk.reject(why)
    assert chk.rejected["position"] == 1


def test_radar_gate_widens_with_the_uncertainties():
    chk = PlausibilityChecker(PlausibilityConfig(radar_gate_m=3.0))
    assert chk.check_radar(110.0, 0.0, 100.0, 0.1) is not None
    assert chk.check_radar(102.0, 0.0, 100.0, 0.1) is None
    assert chk.check_radar(110.0, 2.0, 100.0, 2.0) is None    # 3 + 3·2.83 = 11.5 m gate


def test_history_and_radar_decisions_are_those_of_the_distances():
    """The checks accept at once when a bound is met whatever the rest (a small offset
    sum, a difference inside the fixed gate): the decision and the reason are those of
    the Euclidean jump and the widened gate, on offsets around both thresholds."""
    rng = np.random.default_rng(11)
    cfg = PlausibilityConfig(jump_max_m=3.0, radar_gate_m=3.0)
    chk = PlausibilityChecker(cfg)
    prev = _msg(seq=0)
    chk.remember(prev)
    for _ in range(3000):
        r = rng.choice([rng.uniform(0, 6), 3.0, 1.5, 1.5 * np.sqrt(2)]) * rng.choice([1.0, 1 + 1e-15])
        a = rng.uniform(0, 2 * np.pi) if rng.random() < 0.8 else rng.choice([0.0, np.pi / 4])
        xy = prev.xy[1:].copy()
        xy = np.vstack([xy, xy[-1] + (xy[-1] - xy[-2])])
        xy[0] += r * np.array([np.cos(a), np.sin(a)])
        msg = V2VMessage(sender=2, seq=1, t_send=0.1, dt=0.1, length_m=4.75, width_m=1.8,
                         regime=Regime.OPERATIONAL, xy=xy, cov=np.zeros((21, 2, 2)))
        jump = float(np.hypot(float(xy[0, 0]) - float(prev.xy[1, 0]),
                              float(xy[0, 1]) - float(prev.xy[1, 1])))
        want = f"position jump {jump:.1f} m from its last plan" if jump > 3.0 else None
        assert chk.check_history(msg) == want
        sc, sr = rng.choice([0.0, rng.uniform(0, 2)]), rng.uniform(0, 2)
        diff = abs(100.0 + r - 100.0)
        gate = 3.0 + 3.0 * float(np.hypot(sc, sr))
        want = f"radar track {diff:.1f} m away (gate {gate:.1f} m)" if diff > gate else None
        assert chk.check_radar(100.0 + r, sc, 100.0, sr) == want


def test_disabled_checks_accept_anything_and_config_names_fields():
    assert PlausibilityChecker(PlausibilityConfig(enabled=False)).check(_msg(v=140.0)) is None
    with pytest.raises(ConfigError, match="jump_max_m"):
        build(PlausibilityConfig, {"jump_max_m": 0})


def test_physics_and_history_checks_equal_their_numpy_operations():
    """The native extremes and the float interpolation give NumPy's numbers (the reasons'
    texts carry them), on random plans of 2 and 21 nodes."""
    import numpy as np

    from platoonmpc.comm import _native
    from platoonmpc.comm.message import V2VMessage, node_numbers
    from platoonmpc.comm.plausibility import _at_node_time

    rng = np.random.default_rng(8)
    for trial in range(400):
        n = 2 if trial % 10 == 0 else 21
        xy = np.cumsum(rng.normal(0, 3.0, (n, 2)) * rng.choice([0.1, 1.0, 30.0]), axis=0)
        dt = rng.choice([0.05, 0.1, 0.37])
        vel = (xy[1:] - xy[:-1]) / dt
        want_v = np.hypot(vel[:, 0], vel[:, 1]).max()
        got = _native.plan_extremes(np.ascontiguousarray(xy), dt)
        if got is None:
            return  # no compiler: the NumPy path is the only one
        assert got[0] == want_v
        if n >= 3:
            dv = vel[1:] - vel[:-1]
            assert got[1] == (np.hypot(dv[:, 0], dv[:, 1]) / dt).max()
        u = float(rng.choice([0.0, n - 1.0, float(rng.integers(n)), rng.uniform(0, n - 1)]))
        nodes = node_numbers(n)
        assert _at_node_time(u, xy) == (np.interp(u, nodes, xy[:, 0]), np.interp(u, nodes, xy[:, 1]))
    msg = V2VMessage(1, 0, 0.0, 0.1, 4.0, 1.8, 0, np.c_[np.arange(21.0) * 9.0, np.zeros(21)],
                     np.zeros((21, 2, 2)))
    assert PlausibilityChecker(PlausibilityConfig()).check_physics(msg) == \
        "speed 90.0 m/s beyond 70"


def test_plan_extremes_extension_and_ctypes_calls_agree():
    """The extension module's call on the plan in place and the ctypes call on its copy
    (no extension module, or a plan it does not take): the same bits, NaN and inf too."""
    import numpy as np

    from platoonmpc.comm import _native

    rng = np.random.default_rng(9)
    if _native.plan_extremes(np.zeros((3, 2)), 0.1) is None:
        return  # no compiler: the NumPy path is the only one
    saved = list(_native._CALLS)
    for trial in range(500):
        n = int(rng.choice([2, 3, 21]))
        xy = np.cumsum(rng.normal(0, 3.0, (n, 2)), axis=0)
        if trial % 9 == 0:
            xy[rng.integers(n), rng.integers(2)] = rng.choice([np.nan, np.inf])
        dt = float(rng.choice([0.05, 0.1, 0.37]))
        got = _native.plan_extremes(xy, dt)
        _native._CALLS[:] = [None]
        try:
            want = _native.plan_extremes(xy, dt)
        finally:
            _native._CALLS[:] = saved
        assert np.array_equal(np.array(got), np.array(want), equal_nan=True)
        wide = np.repeat(xy, 2, axis=0)[::2]  # not contiguous: the copying call
        assert np.array_equal(np.array(_native.plan_extremes(wide, dt)), np.array(want),
                              equal_nan=True)
