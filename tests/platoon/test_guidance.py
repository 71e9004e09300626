"""The follower's reference and rear-end data per regime, on hand-made predictions."""

import numpy as np
import pytest

from platoonmpc.comm.message import Regime
from platoonmpc.platoon.guidance import follower_reference, front_bound
from platoonmpc.platoon.neighbour import NeighbourPrediction

D0 = 14.0


def _pred(sender, s, sigma=0.0, regime=Regime.OPERATIONAL):
    s = np.asarray(s, float)
    return NeighbourPrediction(sender, 0, regime, 4.75, 1.8, 0.1, s, np.full_like(s, sigma),
                               np.zeros_like(s))


W_PLF = np.array([0.5, 0.0, 0.5, 0.0])  # car 3 listens to the leader and to car 2


def test_operational_is_eq2_shifted_by_the_own_extra_gap():
    heard = {0: _pred(0, [100.0, 102.0]), 2: _pred(2, [71.0, 73.0])}
    gap = np.array([14.0, 14.0])
    ref = follower_reference(3, Regime.OPERATIONAL, W_PLF, (0, 2), heard, 2, gap, D0, None)
    np.testing.assert_allclose(ref, [0.5 * (100 - 42) + 0.5 * (71 - 14),
                                     0.5 * (102 - 42) + 0.5 * (73 - 14)])
    ref2 = follower_reference(3, Regime.OPERATIONAL, W_PLF, (0, 2), heard, 2, gap + 3.0, D0, None)
    np.testing.assert_allclose(ref2, ref - 3.0)


def test_formation_offsets_keep_every_term_on_the_same_slot():
    """Car 2 means to be 10 m behind its slot (its gap still open after a transition):
    car 3 in formation behind it follows car 2, not the leader's far slot, and
    broadcasts the same offset on."""
    heard = {0: _pred(0, [100.0]), 2: _pred(2, [62.0])}
    object.__setattr__(heard[2], "formation_offset_m", 10.0)
    gap = np.array([14.0])
    ref = follower_reference(3, Regime.OPERATIONAL, W_PLF, (0, 2), heard, 2, gap, D0, None)
    np.testing.assert_allclose(ref, [62.0 - 14.0])   # both terms: 48 m
    from platoonmpc.platoon.guidance import formation_offset
    assert formation_offset(heard, 2, 14.0, D0) == 10.0
    assert formation_offset(heard, 2, 20.0, D0) == 16.0


def test_degraded_uses_the_predecessor_and_acc_the_radar_track():
    heard = {0: _pred(0, [100.0]), 2: _pred(2, [71.0])}
    gap = np.array([30.0])
    track = (np.array([70.0]), np.array([0.2]))
    deg = follower_reference(3, Regime.DEGRADED, W_PLF, (0, 2), heard, 2, gap, D0, track)
    acc = follower_reference(3, Regime.ACC, W_PLF, (0, 2), heard, 2, gap, D0, track)
    np.testing.assert_allclose(deg, [40.0])   # the lower of V2V (71) and radar (70), − g
    np.testing.assert_allclose(acc, [40.0])
    no_track = follower_reference(3, Regime.DEGRADED, W_PLF, (0, 2), heard, 2, gap, D0, None)
    np.testing.assert_allclose(no_track, [41.0])
    assert follower_reference(3, Regime.ACC, W_PLF, (0, 2), {}, 2, gap, D0, None) is None


@pytest.mark.parametrize("regime", list(Regime))
def test_a_constant_gap_as_a_float_is_the_gap_array(regime):
    """A gap the same at every node may be given as one float: the reference is the
    array's bit for bit in every regime (the car's per-step call)."""
    heard = {0: _pred(0, [100.0, 102.0, 104.1]), 2: _pred(2, [71.0, 73.0, 75.3])}
    object.__setattr__(heard[2], "formation_offset_m", 0.7)
    track = (np.array([70.5, 72.9, 75.0]), np.array([0.2, 0.3, 0.4]))
    for g in (14.0, 17.3, 0.1):
        for tr in (track, None):
            a = follower_reference(3, regime, W_PLF, (0, 2), heard, 2, np.full(3, g), D0, tr)
            b = follower_reference(3, regime, W_PLF, (0, 2), heard, 2, g, D0, tr)
            assert a.tobytes() == b.tobytes()


def test_front_bound_takes_the_more_conservative_source_per_node():
    pred = _pred(2, [50.0, 52.0, 54.0], sigma=0.1)       # V2V: braking announced
    track = (np.array([50.5, 52.0, 53.5]), np.array([0.3, 0.3, 0.3]))
    beta = 1.645
    s, sig = front_bound(Regime.OPERATIONAL, pred, track, beta)
    lower = np.minimum(pred.s - beta * pred.sigma_s, track[0] - beta * track[1])
    np.testing.assert_allclose(s - beta * sig, lower)
    np.testing.assert_allclose(s, [50.0, 52.0, 53.5])     # node 1: equal s, the track's σ
    s_acc, _ = front_bound(Regime.ACC, pred, track, beta)
    np.testing.assert_array_equal(s_acc, track[0])        # ACC: radar track only
    assert front_bound(Regime.OPERATIONAL, None, None, beta) == (None, None)


def test_a_spoofed_message_cannot_loosen_the_rear_end_row():
    spoofed = _pred(2, [60.0, 62.0], sigma=0.05)          # claims 10 m more than it is
    track = (np.array([50.0, 52.0]), np.array([0.2, 0.2]))
    s, _ = front_bound(Regime.OPERATIONAL, spoofed, track, 1.645)
    np.testing.assert_allclose(s, track[0])
    assert s.max() == pytest.approx(52.0)


# ------------------------------------------------------------- closing-rate shaping
TS = 0.1


def _target(n=21, s0=100.0, v=20.0):
    return s0 + v * TS * np.arange(n)


@pytest.mark.parametrize("regime", [Regime.DEGRADED, Regime.ACC])
def test_a_car_behind_closes_at_the_set_rate_then_follows_the_target(regime):
    from platoonmpc.platoon.guidance import shaped_reference
    target, s_own, rate = _target(), 97.0, 1.0            # 3 m behind its target
    ref = shaped_reference(target, s_own, regime, TS, rate)
    assert ref[0] == pytest.approx(s_own)                 # no error at the fixed node
    # 3 m at 1 m/s takes 3 s, longer than this 2 s horizon: the target's speed + 1 m/s
    np.testing.assert_allclose(np.diff(ref) - np.diff(target), np.full(20, rate * TS))
    assert target[-1] - ref[-1] == pytest.approx(3.0 - rate * TS * 20)
    ref_fast = shaped_reference(target, 99.5, regime, TS, rate)   # 0.5 m: 5 steps
    np.testing.assert_allclose(ref_fast[5:], target[5:])
    np.testing.assert_allclose(ref_fast[:6], target[:6] - np.maximum(0.5 - 0.1 * np.arange(6), 0))


@pytest.mark.parametrize("regime", [Regime.DEGRADED, Regime.ACC])
def test_a_car_too_close_opens_at_the_set_rate_then_follows_the_target(regime):
    """The mirror of closing: 3 m too close, opening at 1 m/s relative to the target
    (the old law kept the target, i.e. the full 3 m error at every node)."""
    from platoonmpc.platoon.guidance import shaped_reference
    target, s_own, rate = _target(), 103.0, 1.0
    ref = shaped_reference(target, s_own, regime, TS, 1.0, rate)
    assert ref[0] == pytest.approx(s_own)                 # no error at the fixed node
    np.testing.assert_allclose(np.diff(target) - np.diff(ref), np.full(20, rate * TS))
    assert ref[-1] - target[-1] == pytest.approx(3.0 - rate * TS * 20)
    ref_fast = shaped_reference(target, 100.5, regime, TS, 1.0, 0.5)  # 0.5 m at 0.5 m/s
    np.testing.assert_allclose(ref_fast[10:], target[10:])
    np.testing.assert_allclose(ref_fast[:11],
                               target[:11] + np.maximum(0.5 - 0.05 * np.arange(11), 0))


def test_the_shaped_reference_is_continuous_in_the_error():
    """Both sides meet at e_0 = 0: the reference moves by no more than the change of the
    car's position, node by node (independently: |Δref_k| ≤ |Δs_own|)."""
    from platoonmpc.platoon.guidance import shaped_reference
    target = _target()
    prev = None
    for s_own in np.linspace(99.0, 101.0, 401):           # through e_0 = 0
        ref = shaped_reference(target, s_own, Regime.ACC, TS, 1.0, 2.0)
        if prev is not None:
            assert np.max(np.abs(ref - prev)) <= 0.005 + 1e-12
        prev = ref


def test_a_car_behind_a_braking_predecessor_holds_its_gap():
    """hold (the predecessor filter sees a brake): a car behind its target does not
    close; the reference keeps its present gap to the target, moving with the target's
    speed (velocity matching); a car too close still opens."""
    from platoonmpc.platoon.guidance import shaped_reference
    target = 100.0 + np.cumsum(np.r_[0.0, np.full(20, 2.0) - 0.06 * np.arange(20)])
    ref = shaped_reference(target, 97.0, Regime.ACC, TS, 1.0, 1.0, hold=True)
    np.testing.assert_allclose(ref, target - 3.0)
    np.testing.assert_allclose(shaped_reference(target, 103.0, Regime.ACC, TS, 1.0, 1.0,
                                                hold=True),
                               shaped_reference(target, 103.0, Regime.ACC, TS, 1.0, 1.0))


def test_rate_zero_or_operation_keeps_the_target():
    from platoonmpc.platoon.guidance import shaped_reference
    target = _target()
    for args in ((103.0, Regime.ACC, 1.0, 0.0),         # opening rate 0: at once
                 (103.0, Regime.ACC, 1.0, None),        # (the old law's too-close side)
                 (97.0, Regime.OPERATIONAL, 1.0, 1.0),  # eq. (2) as the paper has it
                 (97.0, Regime.ACC, 0.0, 1.0),          # closing rate 0: shaping off
                 (100.0, Regime.ACC, 1.0, 1.0)):        # on target
        s_own, regime, close, open_ = args
        assert shaped_reference(target, s_own, regime, TS, close, open_) is target


def test_close_rate_is_validated_with_its_field_name():
    from platoonmpc.config import build
    from platoonmpc.errors import ConfigError
    from platoonmpc.supervisor.regime import SupervisorConfig
    with pytest.raises(ConfigError, match="close_rate_mps"):
        build(SupervisorConfig, {"close_rate_mps": -1.0})


def test_open_rate_is_validated_with_its_field_name():
    from platoonmpc.config import build
    from platoonmpc.errors import ConfigError
    from platoonmpc.supervisor.regime import SupervisorConfig
    with pytest.raises(ConfigError, match="open_rate_mps"):
        build(SupervisorConfig, {"open_rate_mps": -1.0})


def test_front_bound_native_equals_the_numpy_path():
    """The native choice of front_bound (platoon._native) is NumPy's bit for bit: random
    data, near ties, NaN, ±inf; the track itself where it is the lower everywhere; arrays
    it does not take (other lengths, dtypes, strides) give None (the NumPy path)."""
    from platoonmpc.platoon import _native
    x = np.zeros(4)
    if _native.front_bound(1.0, (x, x), x, x) is None:
        pytest.skip("no compiler or Python headers: the NumPy path only")
    rng = np.random.default_rng(11)
    saved = list(_native._MODULE)
    for trial in range(3000):
        n = int(rng.integers(1, 30))
        s_t, sig_t = rng.normal(50, 1, n), rng.uniform(0, 1, n)
        gap = rng.choice([rng.uniform(-0.1, 2.0), 0.0, 1e-13])
        s_p, sig_p = s_t + gap, sig_t.copy()
        if trial % 2:
            sig_p = rng.uniform(0, 1, n)
        if trial % 7 == 0:
            arr = (s_t, sig_t, s_p, sig_p)[trial % 4]
            arr[rng.integers(n)] = rng.choice([np.nan, np.inf, -np.inf])
        beta = float(rng.choice([1.645, 0.0, 2.5]))
        track = (s_t, sig_t)
        pred = _pred(2, list(s_p), sigma=0.0)
        object.__setattr__(pred, "sigma_s", sig_p)
        with np.errstate(invalid="ignore"):
            got = front_bound(Regime.OPERATIONAL, pred, track, beta)
            _native._MODULE[:] = [None]
            try:
                want = front_bound(Regime.OPERATIONAL, pred, track, beta)
            finally:
                _native._MODULE[:] = saved
        assert (got is track) == (want is track)
        for g, w in zip(got, want):
            assert np.array_equal(g, w, equal_nan=True)
            assert np.array_equal(np.signbit(g), np.signbit(w))
    assert _native.front_bound(1.0, (x, x), x, np.zeros(3)) is None
    assert _native.front_bound(1.0, (x, x), x, np.zeros(4, np.float32)) is None
    assert _native.front_bound(1.0, (x, x), x, np.zeros(8)[::2]) is None
