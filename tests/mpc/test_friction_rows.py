"""Friction rows (III-B.4) of the GP-corrected model against a hand-computed polygon."""

import numpy as np
import pytest

from platoonmpc.mpc import stage as st
from platoonmpc.mpc.problem import MpccProblem
from platoonmpc.mpc.settings import default_config
from platoonmpc.road.centerline import Centerline
from platoonmpc.sim.metrics import friction_violations
from platoonmpc.sim.runner import run_single
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.vehicle import PAPER_CAR
from platoonmpc.vehicle.params import G

N = 4
REF = Centerline(np.c_[np.linspace(0, 400, 60), 0.002 * np.linspace(0, 400, 60) ** 2],
                 left_width=1.8, right_width=1.8)


def _qp(gp_on: bool, mu_J: np.ndarray, margin: np.ndarray):
    """A QP at a braking point on a curve with GP rows ``mu_J`` (N, 24) and friction
    margins ``margin`` (N+1,) written into the stage parameters."""
    cfg = default_config(N=N, gp={"enabled": gp_on})
    prob = MpccProblem(PAPER_CAR, cfg)
    rng = np.random.default_rng(7)
    s = 150.0 + 2.5 * np.arange(N + 1)
    fr = REF.frame(s)
    x = np.zeros((N + 1, 7))
    x[:, :2], x[:, 2], x[:, 6] = fr.xy, fr.heading, s
    x[:, 3] = 26.0 - 0.8 * np.arange(N + 1)
    x[:, 4], x[:, 5] = 0.05 * rng.normal(size=N + 1), 0.1 + 0.01 * rng.normal(size=N + 1)
    u = np.c_[-0.8 + 0.05 * rng.normal(size=N), 0.01 * rng.normal(size=N), x[1:, 3]]
    u_prev = np.array([-0.75, 0.004, 26.0])
    prob.P_rows[:N, st.P_GP] = mu_J
    prob.P_rows[:, st.P_FRIC] = margin
    qp = prob.build(x, u, u_prev, fr, s + 1.0, np.zeros(N + 1), np.full(N + 1, np.inf))
    return cfg, prob, qp, x, u, u_prev, fr


def _rows_by_hand(cfg, x, u, u_prev, kappa, mu_J, margin, gp_on):
    """Facet rows cos θ a_x + sin θ a_y ≤ μ g cos(π/n) − |cos θ| m at each stage, with the
    traction law written out, a_x + (μ_vx + J_vx dz)/T_s (J_vx's v_x, D, D_prev entries)
    and a_y = κ v_x²: returns the
    gradients w.r.t. (v_x, v_y, ω, D_prev, δ_prev), (ΔD, Δδ) and the upper bounds."""
    p, Ts, nf = PAPER_CAR, cfg.Ts, cfg.limits.friction_facets
    a_lim = cfg.limits.mu * G * np.cos(np.pi / nf)
    out = []
    uext = np.vstack([u_prev, u])
    for t in range(N):
        v, D = x[t, 3], uext[t + 1, 0]
        ax = ((p.Cm1 - p.Cm2 * v) * D - p.Croll - p.Cd * v**2) / p.m
        dax = np.array([(-p.Cm2 * D - 2 * p.Cd * v) / p.m, 0, 0, (p.Cm1 - p.Cm2 * v) / p.m, 0])
        dax_u = np.array([(p.Cm1 - p.Cm2 * v) / p.m, 0.0])
        if gp_on:
            mu, J = mu_J[t, 0], mu_J[t, 3:10]        # v_x row of J over z = [v, u, u_prev]
            ax += mu / Ts
            # only the longitudinal entries (v_x, D, D_prev) of J: a_y is the path's, and
            # lateral entries would let the QP trade steering for braking budget
            dax += np.r_[J[0], 0.0, 0.0, J[3] + J[5], 0.0] / Ts
            dax_u += np.r_[J[3], 0.0] / Ts
        ay, day = kappa[t] * v**2, np.array([2 * kappa[t] * v, 0, 0, 0, 0])
        for j in range(nf):
            c, s = np.cos(2 * np.pi * j / nf), np.sin(2 * np.pi * j / nf)
            m = abs(c) * margin[t] if gp_on else 0.0
            out.append((t, j, c * dax + s * day, c * dax_u, a_lim - m - (c * ax + s * ay)))
    return out


@pytest.mark.parametrize("gp_on", [True, False], ids=["gp-on", "gp-off"])
def test_friction_rows_match_the_hand_computed_polygon(gp_on):
    rng = np.random.default_rng(1)
    mu_J = np.c_[-0.3 + 0.01 * rng.normal(size=(N, 3)), 0.05 * rng.normal(size=(N, 21))]
    margin = 0.2 + 0.1 * rng.random(N + 1)
    cfg, prob, qp, x, u, u_prev, fr = _qp(gp_on, mu_J, margin)
    T, Tw = prob.T_xi, prob.T_du
    cols = [3, 4, 5, 7, 8]                     # v_x, v_y, ω, D_prev, δ_prev in ξ
    for t, j, grad, grad_u, ub in _rows_by_hand(cfg, x, u, u_prev, fr.kappa, mu_J, margin, gp_on):
        C, D = qp.C[t, 1 + j] / T, qp.D[t, 1 + j] / Tw
        np.testing.assert_allclose(C[cols], grad, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.delete(C, cols), 0.0, atol=1e-12)   # X, Y, ψ, s, v_θ
        np.testing.assert_allclose(D[:2], grad_u, rtol=1e-9, atol=1e-9)
        assert D[2] == 0.0
        np.testing.assert_allclose(qp.ug[t, 1 + j], ub, rtol=1e-10, atol=1e-9)


def test_gp_off_rows_ignore_gp_parameters():
    """With the GP off the rows are the paper's whatever the GP parameter rows hold."""
    zero = _qp(False, np.zeros((N, 24)), np.zeros(N + 1))[2]
    full = _qp(False, np.ones((N, 24)), np.ones(N + 1))[2]
    nf = default_config().limits.friction_facets
    rows = slice(1, 1 + nf)
    for key in ("C", "D", "ug"):
        np.testing.assert_array_equal(getattr(full, key)[:, rows], getattr(zero, key)[:, rows])


def test_single_braking_keeps_measured_acceleration_in_the_circle_with_the_gp():
    """The plant brakes up to 9.4 m/s² at D = −1 (the traction law: 6.7–7.2); with the
    GP-corrected a_x and its margin the measured acceleration stays inside μ g (it left it
    on 6 steps with the nominal a_x)."""
    run = load_run_config(scenario_file("single-braking")).replace(
        scenario={"duration_s": 16.0}, controller={"gp": {"enabled": True}})
    log, counters = run_single(run, progress=False)
    assert friction_violations(log, run.controller.limits.mu, run.controller.Ts) == 0
    assert counters["qp_failures"] == 0
    assert np.min(log["vx"]) < 7.0             # the braking to 6 m/s happened


@pytest.mark.parametrize("gp_on", [False, True], ids=["gp-off", "gp-on"])
def test_a_stopped_tail_of_a_braking_plan_may_speed_up_again(gp_on):
    """A plan braked to a stop by its last node (v̄_N = 0.13 m/s, D = −1): the friction
    rows took the low-speed model's brake fade, linearised at its foot (≈ 18 m/s² of
    braking per m/s), so the braking facet at node N allowed v_N ≤ 0.54 m/s, whatever the
    rest of the plan: a car kept planning "drive on, then stop at the horizon's end" (the
    reliability campaign's lane violations). The rows now take eq. (1)'s traction law,
    which bounds the faded braking force: the facet hardly depends on v_x and, at D = −1,
    cannot bind (7.8 m/s² at most, below μ g cos(π/16) = 8.66)."""
    cfg = default_config(N=N, gp={"enabled": gp_on})
    prob = MpccProblem(PAPER_CAR, cfg)
    s = 10.0 + np.array([0.0, 1.0, 1.6, 1.9, 2.0])
    fr = REF.frame(s)
    x = np.zeros((N + 1, 7))
    x[:, :2], x[:, 2], x[:, 6] = fr.xy, fr.heading, s
    x[:, 3] = [6.0, 4.0, 2.0, 0.6, 0.13]
    u = np.c_[np.full(N, -1.0), np.zeros(N), x[1:, 3]]
    qp = prob.build(x, u, np.array([-1.0, 0.0, 6.0]), fr, s, np.zeros(N + 1),
                    np.full(N + 1, np.inf))
    brake = 1 + cfg.limits.friction_facets // 2  # the facet θ = π: −a_x ≤ μ g cos(π/n)
    dv = qp.C[N, brake, 3] / prob.T_xi[3]        # ∂(−a_x)/∂v_x at node N [1/s]
    assert abs(dv) < 0.1
    assert qp.ug[N, brake] > 0.5                 # the facet is far from binding
