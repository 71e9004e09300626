"""Link grades, the regime transition table with hysteresis and dwell, the gap reference."""

import numpy as np
import pytest

from platoonmpc.comm.message import Regime
from platoonmpc.config import build
from platoonmpc.errors import ConfigError
from platoonmpc.supervisor import GapReference, LinkMonitor, LinkQuality, Supervisor, SupervisorConfig

TS = 0.1


def _feed(mon, pattern, t0=0.0, senders=(0, 1)):
    """Step the monitor along ``pattern`` (per step: the set of senders heard)."""
    t = t0
    for heard in pattern:
        mon.update(t, {j: t for j in heard})
        t += TS
    return t


def test_link_grades_follow_consecutive_misses_and_ratio():
    mon = LinkMonitor([0], TS, window_s=1.0, fair_missed=2, poor_missed=8,
                      fair_ratio=0.8, poor_ratio=0.4)
    assert mon.quality(0) == LinkQuality.POOR  # never heard
    _feed(mon, [{0}] * 10)
    assert mon.quality(0) == LinkQuality.GOOD and mon.ratio(0) == 1.0
    _feed(mon, [set()])
    assert mon.missed(0) == 1 and mon.quality(0) == LinkQuality.GOOD
    _feed(mon, [set()])
    assert mon.missed(0) == 2 and mon.quality(0) == LinkQuality.FAIR
    _feed(mon, [set()] * 6)
    assert mon.missed(0) == 8 and mon.quality(0) == LinkQuality.POOR
    # every other message lost: never 2 in a row, but the window's ratio is 0.5 < 0.8
    mon2 = LinkMonitor([0], TS, window_s=1.0)
    _feed(mon2, [{0}, set()] * 10)
    assert mon2.missed(0) <= 1 and mon2.ratio(0) == pytest.approx(0.5)
    assert mon2.quality(0) == LinkQuality.FAIR
    _feed(mon2, [{0}, set(), set()] * 4)  # one in three: ratio ≈ 0.33 < 0.4
    assert mon2.quality(0) == LinkQuality.POOR


def test_window_ratio_is_the_window_count_over_its_length():
    """The delivery ratio kept step by step is the window's count of fresh periods over
    its length, exactly, while it fills and after (random losses on two links)."""
    rng = np.random.default_rng(3)
    mon = LinkMonitor([0, 2], TS, window_s=0.7)
    seen = {0: [], 2: []}
    for k in range(60):
        heard = {j for j in (0, 2) if rng.random() < 0.6}
        _feed(mon, [heard], t0=k * TS)
        for j in (0, 2):
            seen[j].append(j in heard)
            window = seen[j][-mon.n_window:]
            assert mon.ratio(j) == sum(window) / len(window)


def test_transition_table_with_hysteresis_and_dwell():
    cfg = SupervisorConfig(upgrade_dwell_s=3.0, min_dwell_s=1.0)
    mon = LinkMonitor([0, 2], TS, window_s=cfg.window_s)
    sup = Supervisor(3, cfg, listens=(0, 2), predecessor=2)
    t = 0.0
    regimes = []

    def run(pattern):
        nonlocal t
        for heard in pattern:
            mon.update(t, {j: t for j in heard})
            regimes.append(sup.step(t, mon))
            t += TS

    run([{0, 2}] * 30)
    assert sup.regime == Regime.OPERATIONAL and not sup.transitions
    run([{2}] * 2)  # the leader's link: two misses → fair → degraded at once
    assert sup.regime == Regime.DEGRADED
    assert sup.transitions[-1].as_dict()["to"] == "degraded"
    run([set()] * 8)  # the predecessor's link poor → ACC at once
    assert sup.regime == Regime.ACC
    # links back: the grade is good again after the first fresh message, yet the
    # upgrade waits until the window ratio recovers and the dwell has passed
    t_back = t
    run([{0, 2}] * 60)
    ups = [tr for tr in sup.transitions if tr.new < tr.old]
    assert len(ups) == 1 and ups[0].new == Regime.OPERATIONAL
    assert ups[0].t - t_back >= cfg.upgrade_dwell_s - 1e-9
    # flapping (one loss in five): stays degraded, never upgrades while it lasts
    n = len(sup.transitions)
    run([{0, 2}, {0, 2}, {2}, {2}, {0, 2}] * 12)
    assert all(tr.new != Regime.OPERATIONAL for tr in sup.transitions[n + 1:])
    visited = [tr.as_dict()["to"] for tr in sup.transitions]
    assert visited[:3] == ["degraded", "acc", "operational"]


def test_leader_and_disabled_supervisor_never_switch():
    mon = LinkMonitor([1], TS)
    lead = Supervisor(0, SupervisorConfig(), listens=(), predecessor=None)
    fixed = Supervisor(2, SupervisorConfig(enabled=False, initial="acc"), listens=(1,),
                       predecessor=1)
    for k in range(30):
        mon.update(k * TS, {1: k * TS})
        assert lead.step(k * TS, mon) == Regime.OPERATIONAL
        assert fixed.step(k * TS, mon) == Regime.ACC


def test_gap_reference_is_continuous_rate_and_accel_limited():
    cfg = SupervisorConfig(gap_rate_max_mps=2.0, gap_accel_max_mps2=1.0)
    g = GapReference(cfg, d0=14.0, Ts=TS)
    gaps = []
    for k in range(650):
        regime = Regime.OPERATIONAL if k < 50 or k >= 330 else Regime.ACC
        gaps.append(g.step(regime, 22.0, 21)[0])
    gaps = np.array(gaps)
    target = 10.0 + 1.2 * 22.0
    # the blend of (d_min, h) lasts T = max(15/8 1.25 Δ/ṙ, √(10/√3 1.25 Δ/a)) = 26.25 s for
    # Δ = 22.4 m
    assert gaps[0] == 14.0 and gaps[49] == 14.0
    assert gaps[50 + 261] < target < gaps[50 + 263] + 1e-9
    assert gaps[329] == pytest.approx(target, abs=1e-9)   # opened to the ACC policy
    assert gaps[-1] == pytest.approx(14.0, abs=1e-9)      # and closed again
    rate = np.diff(gaps) / TS
    assert np.abs(rate).max() <= 2.0 + 1e-6               # no jump: |rate| ≤ 2 m/s
    assert np.abs(np.diff(rate)).max() <= 1.0 * TS + 1e-6  # |Δrate| ≤ 1 m/s² · Ts


def test_gap_advance_is_step_at_every_node():
    """advance (the car's call) and step move the same blend: step's array holds
    advance's gap at every node, through transitions."""
    cfg = SupervisorConfig()
    a, b = GapReference(cfg, 14.0, TS), GapReference(cfg, 14.0, TS)
    regimes = [Regime.OPERATIONAL] * 5 + [Regime.DEGRADED] * 40 + [Regime.ACC] * 30 \
        + [Regime.OPERATIONAL] * 60
    for k, regime in enumerate(regimes):
        v = 20.0 + np.sin(0.1 * k)
        got = a.advance(regime, v, measured=15.0)
        arr = b.step(regime, v, 21, measured=15.0)
        assert type(got) is float and got == a.gap
        assert arr.shape == (21,) and (arr == got).all()
    # the blend's end is kept once reached: the same gaps as computing it every step
    kept, afresh = GapReference(cfg, 14.0, TS), GapReference(cfg, 14.0, TS)
    reached = 0
    for k, regime in enumerate([Regime.OPERATIONAL] * 20 + [Regime.DEGRADED] * 300
                               + [Regime.ACC] * 300 + [Regime.OPERATIONAL] * 450):
        v = 20.0 + 5.0 * np.sin(0.05 * k)
        afresh._reached = None
        assert kept.advance(regime, v, measured=15.0) == afresh.advance(regime, v,
                                                                         measured=15.0)
        reached += kept._reached is not None
    assert reached > 400  # every regime held long enough to reach its end


def test_time_headway_acts_at_once_and_the_first_gap_is_the_measured_one():
    g = GapReference(SupervisorConfig(), d0=14.0, Ts=TS)
    first = g.step(Regime.ACC, 20.0, 3, measured=20.0)[0]
    assert first == pytest.approx(20.0)  # starts where the car is
    for _ in range(400):
        g.step(Regime.ACC, 20.0, 3)
    at20 = g.step(Regime.ACC, 20.0, 3)[0]
    at10 = g.step(Regime.ACC, 10.0, 3)[0]   # the speed feedback is immediate
    assert at20 == pytest.approx(10.0 + 1.2 * 20.0) and at10 == pytest.approx(10.0 + 1.2 * 10.0)


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="upgrade_dwell_s"):
        build(SupervisorConfig, {"upgrade_dwell_s": -1})
    with pytest.raises(ConfigError, match="initial"):
        build(SupervisorConfig, {"initial": "panic"})
