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


def test_a_car_too_close_or_in_operation_keeps_the_target():
    from platoonmpc.platoon.guidance import shaped_reference
    target = _target()
    for args in ((103.0, Regime.ACC, 1.0),              # 3 m too close: open it at once
                 (97.0, Regime.OPERATIONAL, 1.0),        # eq. (2) as the paper has it
                 (97.0, Regime.ACC, 0.0)):               # rate 0: shaping off
        s_own, regime, rate = args
        assert shaped_reference(target, s_own, regime, TS, rate) is target


def test_close_rate_is_validated_with_its_field_name():
    from platoonmpc.config import build
    from platoonmpc.errors import ConfigError
    from platoonmpc.supervisor.regime import SupervisorConfig
    with pytest.raises(ConfigError, match="close_rate_mps"):
        build(SupervisorConfig, {"close_rate_mps": -1.0})
