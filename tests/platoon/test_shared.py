"""Per-message work shared by the cars of a process (platoon/shared.py): each result is
the one the car would compute alone, malformed bytes are rejected every time, and a
shared prediction cannot be changed by one of its receivers."""

import numpy as np
import pytest

from platoonmpc.comm import Regime, V2VMessage
from platoonmpc.comm.plausibility import PlausibilityChecker, PlausibilityConfig
from platoonmpc.errors import MessageError
from platoonmpc.platoon.neighbour import reconstruct
from platoonmpc.platoon.shared import SharedWork
from platoonmpc.road import load_road

GRA = load_road("gra_a90").lane_reference(1)


def plan(s0=100.0, t_send=1.0, seq=7, cov_scale=0.0, n=21):
    s = s0 + 2.2 * np.arange(n)
    xy = GRA.position(s) + 0.3 * GRA.normal(s)
    cov = cov_scale * np.broadcast_to(np.array([[0.3, 0.1], [0.1, 0.2]]), (n, 2, 2))
    return V2VMessage(sender=0, seq=seq, t_send=t_send, dt=0.1, length_m=4.75, width_m=1.8,
                      regime=Regime.OPERATIONAL, xy=xy, cov=cov, speed_mps=22.0)


def test_decode_is_from_bytes_and_shares_the_object_of_equal_bytes():
    work = SharedWork()
    wire = plan().to_bytes()
    a = work.decode(wire)
    assert a == V2VMessage.from_bytes(wire)
    assert work.decode(bytes(bytearray(wire))) is a          # equal bytes, another object
    assert work.decode(bytearray(wire)) == a                  # mutable: decoded anew


def test_malformed_bytes_are_rejected_every_time():
    work = SharedWork()
    bad = bytearray(plan().to_bytes())
    bad[60] ^= 0xFF
    for _ in range(3):
        with pytest.raises(MessageError, match="checksum"):
            work.decode(bytes(bad))


def test_check_is_the_checkers_verdict_for_its_own_history():
    work = SharedWork()
    cfg = PlausibilityConfig()
    fresh, seasoned = PlausibilityChecker(cfg), PlausibilityChecker(cfg)
    first, jumped = plan(seq=1, t_send=0.9), plan(s0=130.0, seq=2)
    seasoned.remember(first)
    assert work.check(fresh, jumped) is None is fresh.check(jumped)
    why = work.check(seasoned, jumped)        # same message, another sender history
    assert why is not None and why == seasoned.check(jumped)
    assert work.check(PlausibilityChecker(PlausibilityConfig(enabled=False)), jumped) is None


@pytest.mark.parametrize("cov_scale", [0.0, 1.0])
def test_reconstruct_is_reconstruct_and_its_arrays_are_read_only(cov_scale):
    work = SharedWork()
    msg = plan(cov_scale=cov_scale)
    guess = 100.5 + 2.2 * np.arange(21)
    want = reconstruct(msg, GRA, 1.1, 0.1, 21, s_guess=guess, tail_speed_std_mps=0.5)
    got = work.reconstruct(msg, GRA, 1.1, 0.1, 21, guess, 0.5)
    for name in ("s", "sigma_s", "e_c"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
        assert not getattr(got, name).flags.writeable
    assert (got.sender, got.seq, got.age_s) == (want.sender, want.seq, want.age_s)
    assert work.reconstruct(msg, GRA, 1.1, 0.1, 21, guess.copy(), 0.5) is got
    other = work.reconstruct(msg, GRA, 1.1, 0.1, 21, guess + 0.5, 0.5)  # another guess
    np.testing.assert_array_equal(
        other.s, reconstruct(msg, GRA, 1.1, 0.1, 21, s_guess=guess + 0.5).s)
    later = work.reconstruct(msg, GRA, 1.2, 0.1, 21, guess, 0.5)      # another time
    assert later is not got and later.age_s > got.age_s
    with pytest.raises(ValueError):
        got.s[0] = 0.0
