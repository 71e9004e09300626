"""SharedWork.reconstruct_after: the warm reconstruction from a previous one, the same as
forming the guess and calling reconstruct, and shared by receivers of the same basis."""

import numpy as np
import pytest

from platoonmpc.comm import Regime, V2VMessage
from platoonmpc.platoon.neighbour import reconstruct
from platoonmpc.platoon.shared import SharedWork
from platoonmpc.road import load_road

GRA = load_road("gra_a90").lane_reference(1)


def plan(s0, t_send, seq, n=21):
    s = s0 + 2.2 * np.arange(n)
    xy = GRA.position(s) + 0.3 * GRA.normal(s)
    return V2VMessage(sender=0, seq=seq, t_send=t_send, dt=0.1, length_m=4.75, width_m=1.8,
                      regime=Regime.OPERATIONAL, xy=xy, cov=np.zeros((n, 2, 2)), speed_mps=22.0)


@pytest.mark.parametrize("n_msg", [21, 15])
def test_reconstruct_after_is_reconstruct_from_the_interpolated_guess(n_msg):
    work, Ts, N1 = SharedWork(), 0.1, 21
    first = plan(100.0, 0.9, 1, n_msg)
    prev = reconstruct(first, GRA, 1.0, Ts, N1)
    msg = plan(102.2, 1.0, 2, n_msg)
    steps = np.arange(N1) if n_msg == N1 else np.arange(n_msg)
    guess = np.interp(msg.t_send + msg.dt * steps, 1.0 + np.arange(N1) * Ts, prev.s)
    want = reconstruct(msg, GRA, 1.1, Ts, N1, s_guess=guess)
    got = work.reconstruct_after(msg, GRA, 1.1, Ts, N1, 1.0, prev, 0.5)
    for a, b in ((got.s, want.s), (got.sigma_s, want.sigma_s), (got.e_c, want.e_c)):
        assert a.tobytes() == b.tobytes()
    assert work.reconstruct_after(msg, GRA, 1.1, Ts, N1, 1.0, prev, 0.5) is got
    other = reconstruct(first, GRA, 1.0, Ts, N1)  # an equal basis, another object: computed anew
    again = work.reconstruct_after(msg, GRA, 1.1, Ts, N1, 1.0, other, 0.5)
    assert again.s.tobytes() == got.s.tobytes()


@pytest.mark.parametrize("t_prev, Ts", [(1.0, 0.1), (12.3, 0.1), (0.7, 0.05), (1e5 + 0.1, 0.2)])
def test_aligned_nodes_take_the_previous_reconstruction_as_the_guess(t_prev, Ts):
    """A message sent at the previous reconstruction's time with the receiver's node
    spacing has prev's node times: np.interp there is prev.s bit for bit (the path that
    skips it), also for values it could not interpolate between."""
    N1 = 21
    times = t_prev + np.arange(N1) * Ts
    s = 50.0 + 2.2 * np.arange(N1) + np.sin(np.arange(N1))
    s[7], s[8] = np.inf, np.nan
    assert np.interp(t_prev + Ts * np.arange(N1), times, s).tobytes() == s.tobytes()
    work = SharedWork()
    first = plan(100.0, t_prev - Ts, 1)
    prev = reconstruct(first, GRA, t_prev, Ts, N1)
    msg = plan(102.2, t_prev, 2)
    object.__setattr__(msg, "dt", Ts)
    got = work.reconstruct_after(msg, GRA, t_prev + Ts, Ts, N1, t_prev, prev, 0.5)
    guess = np.interp(msg.t_send + msg.dt * np.arange(N1), t_prev + np.arange(N1) * Ts, prev.s)
    want = reconstruct(msg, GRA, t_prev + Ts, Ts, N1, s_guess=guess)
    for a, b in ((got.s, want.s), (got.sigma_s, want.sigma_s), (got.e_c, want.e_c)):
        assert a.tobytes() == b.tobytes()
