"""Neighbour reconstruction (Section II-A): progress of broadcast positions, eq. (13) on
the broadcast covariance against Monte Carlo, and the re-alignment of old messages."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from platoonmpc.comm import Regime, V2VMessage
from platoonmpc.platoon.neighbour import NeighbourPrediction, reconstruct
from platoonmpc.road import load_road

GRA = load_road("gra_a90").lane_reference(1)   # straight to 600 m, R = 350 m left arc
CIRCLE = load_road("circle").lane_reference(0)  # closed
R_ARC = 350.0                                   # arc radius of the carriageway centre


def message(ref, s, d=0.0, cov=None, *, t_send=0.0, dt=0.1, regime=Regime.OPERATIONAL):
    """A message whose node j is at progress s[j], offset d[j] (left) from ``ref``."""
    s = np.asarray(s, float)
    d = np.broadcast_to(np.asarray(d, float), s.shape)
    xy = ref.position(s) + d[:, None] * ref.normal(s)
    if cov is None:
        cov = np.zeros((len(s), 2, 2))
    cov = np.broadcast_to(cov, (len(s), 2, 2))
    return V2VMessage(sender=2, seq=41, t_send=t_send, dt=dt, length_m=4.75, width_m=1.8,
                      regime=regime, xy=xy, cov=cov)


# ---------------------------------------------------------------------- projection
@settings(max_examples=100, deadline=None)
@given(s0=st.floats(1.0, GRA.length - 62.0), n=st.integers(2, 25),
       d=st.floats(-10.0, 10.0), warm=st.booleans(), miss=st.floats(-3.0, 3.0))
def test_progress_and_offset_recovered_on_gra(s0, n, d, warm, miss):
    s = s0 + 2.5 * np.arange(n)
    offsets = d * np.cos(np.arange(n))        # a different offset at every node
    msg = message(GRA, s, offsets, t_send=5.0)
    out = reconstruct(msg, GRA, 5.0, 0.1, n, s_guess=s + miss if warm else None)
    assert np.allclose(out.s, s, rtol=0, atol=1e-6)
    assert np.allclose(out.e_c, offsets, rtol=0, atol=1e-6)


def test_a_decoded_message_without_covariances_is_reconstructed_as_the_sent_one():
    """A message decoded without covariances shares the zero covariances of its size
    (the receiver skips eq. (13) on it); the prediction is the constructed message's,
    bit for bit, and a tiny covariance is not taken for none."""
    from platoonmpc.comm.message import zero_covariances

    s = 120.0 + 2.2 * np.arange(21)
    sent = message(GRA, s, 0.4, t_send=5.0)
    got = V2VMessage.from_bytes(sent.to_bytes())
    assert got.cov is zero_covariances(21) and sent.cov is not zero_covariances(21)
    a, b = (reconstruct(m, GRA, 5.1, 0.1, 21, s_guess=s) for m in (sent, got))
    for x, y in ((a.s, b.s), (a.sigma_s, b.sigma_s), (a.e_c, b.e_c)):
        assert x.tobytes() == y.tobytes()
    assert not a.sigma_s[:-1].any()  # (the last node is past the plan: its tail σ)
    tiny = V2VMessage.from_bytes(message(GRA, s, 0.4, 1e-300 * np.eye(2), t_send=5.0).to_bytes())
    assert reconstruct(tiny, GRA, 5.1, 0.1, 21, s_guess=s).sigma_s.all()


def test_closed_reference_is_unwrapped_across_the_lap():
    L = CIRCLE.length
    s = L - 30.0 + 3.0 * np.arange(21)        # crosses s = L at node 10
    msg = message(CIRCLE, s % L, 1.5)
    out = reconstruct(msg, CIRCLE, 0.0, 0.1, 21)
    assert np.allclose(out.s, s, atol=1e-6) and np.all(np.diff(out.s) > 0)
    # A warm start from the receiver's own (unwrapped, lap 3) history keeps that lap.
    out = reconstruct(msg, CIRCLE, 0.0, 0.1, 21, s_guess=s + 2 * L + 0.4)
    assert np.allclose(out.s, s + 2 * L, atol=1e-6)
    # Starting just after the boundary, without a guess: node 0 in [0, L).
    s = 2.0 + 3.0 * np.arange(21)
    out = reconstruct(message(CIRCLE, s, -2.0), CIRCLE, 0.0, 0.1, 21)
    assert np.allclose(out.s, s, atol=1e-6) and np.allclose(out.e_c, -2.0, atol=1e-6)


# ---------------------------------------------------------------------- re-alignment
V, TS, M = 25.0, 0.1, 21     # speed [m/s], step [s], message nodes


@pytest.mark.parametrize("k0", [0, 7, 123, 4567])
def test_m_steps_old_is_the_fresh_one_shifted_with_its_tail_extended(k0):
    sigma0, sv = 0.4, 0.7
    t_send = k0 * TS
    s = 50.0 + V * TS * np.arange(M)            # constant speed on the straight
    msg = message(GRA, s, 1.0, sigma0 ** 2 * np.eye(2), t_send=t_send)
    fresh = reconstruct(msg, GRA, t_send, TS, M, tail_speed_std_mps=sv)
    assert np.allclose(fresh.sigma_s, sigma0, rtol=1e-12)   # κ = 0: τᵀ(σ²I)τ = σ²
    for m in range(1, 6):
        t_now = (k0 + m) * TS                   # as a simulator's clock computes it
        old = reconstruct(msg, GRA, t_now, TS, M, tail_speed_std_mps=sv)
        assert old.age_s == pytest.approx(m * TS, abs=1e-9)
        # Bit-exact shift by m stages ...
        assert np.array_equal(old.s[:M - m], fresh.s[m:])
        assert np.array_equal(old.sigma_s[:M - m], fresh.sigma_s[m:])
        assert np.array_equal(old.e_c[:M - m], fresh.e_c[m:])
        # ... and the tail continues at the true speed, with the variance growing as
        # σ² = σ²_last + (σ_v τ)², τ the time past the last node.
        assert np.allclose(old.s, 50.0 + V * TS * (m + np.arange(M)), atol=1e-6)
        tau = TS * np.arange(1, m + 1)
        assert np.allclose(old.sigma_s[M - m:] ** 2, sigma0 ** 2 + (sv * tau) ** 2,
                           rtol=1e-12)
        assert np.allclose(old.e_c, 1.0, atol=1e-6)


def test_tail_speed_is_that_of_the_last_two_nodes_and_never_negative():
    t = TS * np.arange(M)
    s = 100.0 + 30.0 * t - 0.5 * 4.0 * t ** 2     # braking at 4 m/s²
    msg = message(GRA, s, 0.0, t_send=1.0)
    out = reconstruct(msg, GRA, 1.0 + 5 * TS, TS, M)
    v_last = (s[-1] - s[-2]) / TS                  # 30 − 4·(1.95 s) = 22.2 m/s
    assert v_last == pytest.approx(22.2)
    assert np.allclose(np.diff(out.s[M - 6:]), v_last * TS, atol=1e-6)
    assert np.allclose(out.s[:M - 5], s[5:], atol=1e-6)
    # A plan whose last step goes backwards (projection noise at a stop): hold still.
    s_back = np.concatenate([s[:-1], [s[-2] - 0.05]])
    out = reconstruct(message(GRA, s_back, 0.0, t_send=1.0), GRA, 1.0 + 5 * TS, TS, M)
    assert np.allclose(out.s[M - 6:], s_back[-1], atol=1e-6)


def test_inside_the_span_mean_and_variance_are_linear_in_time():
    dt, ts, age = 0.2, 0.1, 0.05                  # coarser message, off-grid receiver
    t_msg = dt * np.arange(11)
    s = 200.0 + V * t_msg
    sig2 = 0.1 + 0.3 * np.arange(11) ** 1.5       # isotropic, growing along the plan
    cov = sig2[:, None, None] * np.eye(2)
    out = reconstruct(message(GRA, s, 0.0, cov, t_send=3.0, dt=dt), GRA, 3.0 + age, ts, 25,
                      tail_speed_std_mps=0.0)
    t_rx = age + ts * np.arange(25)               # relative to t_send
    inside = t_rx <= t_msg[-1]
    assert np.allclose(out.s, 200.0 + V * t_rx, atol=1e-6)   # constant speed: exact
    j = np.floor(t_rx[inside] / dt).astype(int)
    f = t_rx[inside] / dt - j
    j1 = np.minimum(j + 1, 10)
    assert np.allclose(out.sigma_s[inside] ** 2, (1 - f) * sig2[j] + f * sig2[j1],
                       rtol=1e-9)
    assert np.allclose(out.sigma_s[~inside], np.sqrt(sig2[-1]), rtol=1e-12)  # σ_v = 0


def test_message_from_the_future_raises():
    msg = message(GRA, 300.0 + np.arange(5.0), t_send=2.0)
    with pytest.raises(ValueError, match="future"):
        reconstruct(msg, GRA, 2.0 - 1e-6, TS, 5)
    out = reconstruct(msg, GRA, 2.0 - 5e-10, TS, 5)   # clock rounding is tolerated
    assert out.age_s == 0.0 and np.allclose(out.s, 300.0 + np.arange(5.0), atol=1e-6)


def test_metadata_and_bad_arguments():
    msg = message(GRA, 300.0 + np.arange(5.0), t_send=2.0, regime=Regime.ACC)
    out = reconstruct(msg, GRA, 2.3, TS, 7)
    assert isinstance(out, NeighbourPrediction)
    assert (out.sender, out.seq, out.regime, out.length_m) == (2, 41, Regime.ACC, 4.75)
    assert out.width_m == pytest.approx(1.8) and out.s.shape == out.sigma_s.shape == (7,)
    for kwargs in ({"Ts": 0.0}, {"n_nodes": 0}, {"s_guess": np.zeros(4)},
                   {"tail_speed_std_mps": -1.0}, {"min_denominator": 0.0}):
        args = {"Ts": TS, "n_nodes": 7} | kwargs
        n_nodes = args.pop("n_nodes")
        with pytest.raises(ValueError):
            reconstruct(msg, GRA, 2.3, n_nodes=n_nodes, **args)


# ---------------------------------------------------------------------- eq. (13)
def rotated_cov(sd_major, sd_minor, angle):
    c, s = np.cos(angle), np.sin(angle)
    Q = np.array([[c, -s], [s, c]])
    return Q @ np.diag([sd_major ** 2, sd_minor ** 2]) @ Q.T


@pytest.mark.parametrize("s_node, e_c, curved", [
    (300.0, 2.0, False),      # straight: σ_s = √(τᵀΣτ), τ = east
    (950.0, 60.0, True),      # in the left arc, towards its centre: 1/(1 − κ e_c) > 1
    (1050.0, -60.0, True),    # in the arc, outside: < 1
])
def test_sigma_s_matches_monte_carlo(s_node, e_c, curved):
    Sigma = rotated_cov(0.6, 0.25, 0.7)
    msg = message(GRA, [s_node, s_node + 2.5], e_c, Sigma)
    out = reconstruct(msg, GRA, 0.0, 0.1, 2)
    rng = np.random.default_rng(20240613)
    n = 40_000
    samples = rng.multivariate_normal(msg.xy[0], Sigma, size=n)
    s_mc = GRA.project(samples).s
    std_mc = np.std(s_mc, ddof=1)
    tol = 6.0 / np.sqrt(2 * n)     # relative: 6 standard errors of a sample std
    assert out.sigma_s[0] == pytest.approx(std_mc, rel=tol)
    tau = GRA.tangent(s_node)
    naive = np.sqrt(tau @ Sigma @ tau)     # eq. (13) without the curvature factor
    if curved:
        kappa = GRA.curvature(s_node)             # lane 1 is the middle lane: κ = 1/R
        assert kappa == pytest.approx(1.0 / R_ARC, rel=1e-3)
        assert out.sigma_s[0] == pytest.approx(naive / (1.0 - kappa * e_c), rel=1e-9)
        assert abs(naive / std_mc - 1.0) > 5 * tol   # the factor is visible in the MC
    else:
        assert tau == pytest.approx([1.0, 0.0], abs=1e-12)
        assert out.sigma_s[0] == pytest.approx(np.sqrt(Sigma[0, 0]), rel=1e-12)


def test_sigma_s_denominator_is_clamped_near_the_centre_of_curvature():
    sigma0 = 0.3
    msg = message(GRA, [1000.0, 1002.0], 300.0, sigma0 ** 2 * np.eye(2))   # 1 − κ e_c ≈ 0.14
    assert reconstruct(msg, GRA, 0.0, 0.1, 2).sigma_s == pytest.approx(sigma0 / 0.5)
    assert reconstruct(msg, GRA, 0.0, 0.1, 2, min_denominator=0.25).sigma_s == \
        pytest.approx(sigma0 / 0.25)
