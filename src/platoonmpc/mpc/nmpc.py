"""Full nonlinear MPCC solved to convergence: the baseline of the RTI controller.

The same optimal control problem as :class:`~platoonmpc.mpc.controller.MpccController`
(Sections III-A, III-B), written as one NLP in multiple-shooting form and solved by a
CasADi ``nlpsol`` plugin (IPOPT by default, ``cfg.nmpc``) at every step, warm-started
from the shifted previous solution. Decision variables: ``x_1 … x_N`` (eq. 9), ``u_0 …
u_{N−1}`` (eq. 10, ``u = [D, δ, v_θ]``) and one slack ``σ_{t,i} ≥ 0`` per soft row;
``x_0`` is the measured state with its projected progress, ``u_{−1}`` the applied input.

Cost (the stage cost of eq. 12 that the RTI controller linearises, same weights)::

    Σ_{t=0}^{N} w_t [q_c e_c² + q_l e_l² + q_φ e_φ² + q_ω ω² + q_S (s − s_ref)²]
        + Σ_{t=0}^{N} u_{t−1}ᵀ R u_{t−1} + Σ_{t=0}^{N−1} Δu_tᵀ S Δu_t
        + Σ_{t,i} ρ1 σ_{t,i} + ½ ρ2 σ_{t,i}²          (w_N = terminal factor, else 1)

with the *exact* errors ``e_c = n(s)·(p − r(s))``, ``e_l = t(s)·(p − r(s))``, ``e_φ = ψ −
Φ(s)``. The road enters as cubic B-spline interpolants of the reference's ``x(s), y(s),
Φ(s), κ(s)`` and corridor widths (knots every ``cfg.nmpc.path_spacing_m``, sampled from
the :class:`~platoonmpc.road.centerline.Centerline`; straight extensions beyond open ends;
two laps on closed roads, with the lap offset of ``s`` and ``Φ`` as parameters). The RTI
controller linearises the same functions: its local arc at ``s̄`` has their value and first
derivatives, so an SQP fixed point of the RTI is a KKT point of this NLP — except that the
RTI freezes the lane slab's normal and borders and the friction row's ``κ`` at ``s̄`` (no
∂/∂s), which matters only while those rows are active.

Constraints: dynamics (eqs. 3, 9, 10, with the optional GP residual mean), boxes on
``v_x`` and ``u`` and on ``Δu`` (III-B.1), lane slab ``lo(s) − σ ≤ e_c ≤ hi(s) + σ``
(III-B.2, corridor tightened by the body margin and ``Δ_lat``), friction polygon
``h_jᵀ [a_x, κ(s) v_x²] ≤ μ g cos(π/n_f) + σ`` (III-B.4) and rear end
``s + e_l / (1 − κ e_c) ≤ s_max + σ`` (III-B.3, eq. 13: the car's own curvilinear
position, :func:`~platoonmpc.mpc.stage.ego_progress`); unlike the RTI controller it does
not raise a rear-end bound to the hardest braking's reach (its module notes). With
``cfg.gp.enabled`` the GP mean is in the dynamics and the uncertainty layer tightens the
lane and rear rows from the warm-start trajectory, as in the RTI.
"""

from __future__ import annotations

import logging
import time

import casadi as ca
import numpy as np

from ..qp import QpStatus
from ..vehicle.params import G, VehicleParams
from .horizon import Context, RecedingHorizonController, StepResult
from .model import NU, NX, Residual, augmented_step, longitudinal_accel_expr
from .settings import MpccConfig
from .stage import ego_progress, n_rows

log = logging.getLogger(__name__)
EXTENSION_M = 200.0  # straight extension of open references beyond their ends [m]
SLACK_FLOOR = 1e-6  # slacks below this are interior-point round-off, reported as 0


def _call_step(g: ca.Function, x, u, u_prev):
    """``g(x, u)``, or ``g(x, u, u_prev)`` when the model takes the previous input."""
    return g(*(x, u, u_prev)[:g.n_in()])


class PathSplines:
    """The reference as smooth functions of progress (CasADi B-spline interpolants).

    Parameters
    ----------
    reference : Centerline
    spacing : float
        Knot spacing [m].

    Attributes
    ----------
    fn : casadi.Function
        ``fn(s) -> [x, y, Φ, κ, w_L, w_R]`` (6×1) at local progress ``s`` [m].
    """

    def __init__(self, reference, spacing: float):
        L = reference.length
        self.closed, self.length = bool(reference.closed), float(L)
        if self.closed:
            s = np.linspace(0.0, 2 * L, int(np.ceil(2 * L / spacing)) + 1)
            fr = reference.frame(s)
            xy, phi, kap = fr.xy, fr.heading, fr.kappa
        else:
            n_ext = int(np.ceil(EXTENSION_M / spacing))
            inner = np.linspace(0.0, L, int(np.ceil(L / spacing)) + 1)
            ext = spacing * np.arange(1, n_ext + 1)
            s = np.concatenate([-ext[::-1], inner, L + ext])
            fr = reference.frame(np.clip(s, 0.0, L))
            ds = (s - np.clip(s, 0.0, L))[:, None]
            xy, phi = fr.xy + ds * fr.tangent, fr.heading
            kap = np.where(ds[:, 0] == 0.0, fr.kappa, 0.0)
        wl, wr = reference.widths(s % L if self.closed else np.clip(s, 0.0, L))
        self.turn = float(reference.heading(np.array([L]))[0] - reference.heading(np.array([0.0]))[0])
        sym = ca.SX.sym("s")
        cols = (xy[:, 0], xy[:, 1], phi, kap, wl, wr)
        parts = [ca.interpolant(f"path{i}", "bspline", [s], np.ascontiguousarray(c, float))(sym)
                 for i, c in enumerate(cols)]
        self.fn = ca.Function("path", [sym], [ca.vertcat(*parts)])

    def offsets(self, s0: float) -> tuple[float, float]:
        """Lap offsets ``(s_off, Φ_off)`` that bring ``s0`` into the sampled first lap."""
        if not self.closed:
            return 0.0, 0.0
        lap = np.floor(s0 / self.length)
        return float(lap * self.length), float(lap * self.turn)


class NmpcProblem:
    """The MPCC as a multiple-shooting NLP for one reference (see the module docstring).

    Parameters
    ----------
    params : VehicleParams
    cfg : MpccConfig
    path : PathSplines
    residual : callable, optional
        GP residual-mean builder (eq. 3); None = nominal model.
    """

    def __init__(self, params: VehicleParams, cfg: MpccConfig, path: PathSplines,
                 residual: Residual | None = None):
        N, w, lim = cfg.N, cfg.weights, cfg.limits
        self.N, self.ng = N, n_rows(cfg)
        ng, nf = self.ng, lim.friction_facets
        X, U, Sg = ca.SX.sym("X", NX, N), ca.SX.sym("U", NU, N), ca.SX.sym("S", ng, N + 1)
        x0, up = ca.SX.sym("x0", NX), ca.SX.sym("u_prev", NU)
        sref, margin = ca.SX.sym("s_ref", 1, N + 1), ca.SX.sym("margin", 1, N + 1)
        off = ca.SX.sym("off", 2)  # lap offsets of s and Φ
        g_fn = augmented_step(params, cfg.Ts, cfg.n_sub, residual)
        stage = self._stage_function(params, cfg, path)
        Xall, Uprev = ca.horzcat(x0, X), ca.horzcat(up, U)
        Ucur = ca.horzcat(U, U[:, -1])  # the input acting at stage t (u_{N−1} at t = N)
        wf = np.ones((1, N + 1))
        wf[0, -1] = w.terminal_factor
        cost, lane, fric, rear = stage.map(N + 1)(Xall, Uprev, Ucur, Sg, sref, margin,
                                                   ca.repmat(off, 1, N + 1), wf)
        dU = U - Uprev[:, :N]
        S = ca.DM(w.S)
        rho = np.array([cfg.soft.lane] + [cfg.soft.friction] * nf + [cfg.soft.rear])
        J = ca.sum2(cost) + ca.sum2(ca.mtimes(S.T, dU**2))
        J += ca.sum2(ca.mtimes(ca.DM(rho[:, 0]).T, Sg) + 0.5 * ca.mtimes(ca.DM(rho[:, 1]).T, Sg**2))
        defect = X - _call_step(g_fn.map(N), Xall[:, :N], U, Uprev[:, :N])
        g = ca.vertcat(ca.vec(defect), ca.vec(dU), ca.vec(lane), ca.vec(fric), ca.vec(rear))
        self._n = {"X": NX * N, "U": NU * N, "S": ng * (N + 1)}
        z = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(Sg))
        p = ca.vertcat(x0, up, sref.T, margin.T, off)
        opts = {"print_time": False, cfg.nmpc.solver: dict(cfg.nmpc.options)}
        self.solver = ca.nlpsol("mpcc_nlp", cfg.nmpc.solver, {"x": z, "p": p, "f": J, "g": g}, opts)
        # bounds
        lbz, ubz = np.full((NX, N), -np.inf), np.full((NX, N), np.inf)
        lbz[3], ubz[3] = lim.v_x
        lbu = np.array([params.D_min, -params.delta_max, 0.0])
        ubu = np.array([params.D_max, params.delta_max, lim.v_theta_max])
        self.lbz = np.concatenate([lbz.ravel("F"), np.tile(lbu, N), np.zeros(ng * (N + 1))])
        self.ubz = np.concatenate([ubz.ravel("F"), np.tile(ubu, N), np.full(ng * (N + 1), np.inf)])
        du = np.array([params.D_rate_max * cfg.Ts, params.delta_rate_max * cfg.Ts, lim.dv_theta_max])
        a_lim = lim.mu * G * np.cos(np.pi / nf)
        self.lbg = np.concatenate([np.zeros(NX * N), np.tile(-du, N), np.tile([0.0, -np.inf], N + 1),
                                   np.full(nf * (N + 1), -np.inf), np.full(N + 1, -np.inf)])
        self._ubg = np.concatenate([np.zeros(NX * N), np.tile(du, N), np.tile([np.inf, 0.0], N + 1),
                                    np.full(nf * (N + 1), a_lim), np.zeros(N + 1)])
        self._rear = slice(self._ubg.size - (N + 1), self._ubg.size)

    @staticmethod
    def _stage_function(params: VehicleParams, cfg: MpccConfig, path: PathSplines) -> ca.Function:
        """Stage cost and soft rows (``row ± σ`` against constant bounds) of one node."""
        w, lim = cfg.weights, cfg.limits
        nf = lim.friction_facets
        x, u_prev, u = ca.SX.sym("x", NX), ca.SX.sym("u_prev", NU), ca.SX.sym("u", NU)
        sig, sref, marg = ca.SX.sym("sig", n_rows(cfg)), ca.SX.sym("s_ref"), ca.SX.sym("margin")
        off, wf = ca.SX.sym("off", 2), ca.SX.sym("wf")
        ref = path.fn(x[6] - off[0])
        phi = ref[2] + off[1]
        t, n = ca.vertcat(ca.cos(phi), ca.sin(phi)), ca.vertcat(-ca.sin(phi), ca.cos(phi))
        d = x[:2] - ref[:2]
        e_c, e_l, e_phi = ca.dot(n, d), ca.dot(t, d), x[2] - phi
        cost = wf * (w.q_c * e_c**2 + w.q_l * e_l**2 + w.q_phi * e_phi**2 + w.q_omega * x[5]**2
                     + w.q_s * (x[6] - sref)**2) + ca.dot(ca.DM(w.R) * u_prev, u_prev)
        m = marg + lim.body_margin_m
        lo, hi = -ref[5] + m, ref[4] - m
        mid = 0.5 * (lo + hi)  # a corridor narrower than the margins collapses to its middle
        lane = ca.vertcat(e_c - ca.fmin(lo, mid) + sig[0], e_c - ca.fmax(hi, mid) - sig[0])
        ax = longitudinal_accel_expr(params, x[3], u[0])
        ay = ref[3] * x[3] ** 2
        th = 2 * np.pi * np.arange(nf) / nf
        fric = ca.DM(np.cos(th)) * ax + ca.DM(np.sin(th)) * ay - sig[1:1 + nf]
        # eq. (13)'s μ_s,ego: the car's own curvilinear position (stage.ego_progress)
        rear = ego_progress(x[6], e_c, e_l, ref[3], cfg.gp.min_denominator) - sig[-1]
        return ca.Function("nmpc_stage", [x, u_prev, u, sig, sref, marg, off, wf],
                           [cost, lane, fric, rear])

    def solve(self, z0: np.ndarray, p: np.ndarray, s_max: np.ndarray):
        """Solve from the initial guess ``z0``; returns ``(z, status, iterations)``."""
        ubg = self._ubg.copy()
        ubg[self._rear] = s_max
        try:
            res = self.solver(x0=z0, p=p, lbx=self.lbz, ubx=self.ubz, lbg=self.lbg, ubg=ubg)
            z = np.asarray(res["x"]).ravel()
            st = self.solver.stats()
        except RuntimeError as err:  # evaluation errors inside the NLP solver
            log.warning("NLP solver error: %s", err)
            return z0, QpStatus.FAILED, -1
        if not np.all(np.isfinite(z)):
            status = QpStatus.FAILED
        elif st.get("success", False):
            status = QpStatus.SOLVED
        elif st.get("return_status") in ("Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded"):
            status = QpStatus.INACCURATE
        else:
            status = QpStatus.FAILED
        return z, status, int(st.get("iter_count", -1))

    def pack(self, x: np.ndarray, u: np.ndarray, sig: np.ndarray) -> np.ndarray:
        """Decision vector from ``x_1..x_N`` (N, 7), ``u`` (N, 3), ``σ`` (N+1, ng)."""
        return np.concatenate([x.ravel(), u.ravel(), sig.ravel()])

    def unpack(self, z: np.ndarray):
        """Inverse of :meth:`pack`."""
        nx, nu = self._n["X"], self._n["U"]
        return (z[:nx].reshape(self.N, NX), z[nx:nx + nu].reshape(self.N, NU),
                z[nx + nu:].reshape(self.N + 1, self.ng))


class NmpcController(RecedingHorizonController):
    """Full-NMPC MPCC of one car, same interface as :class:`MpccController`.

    Parameters
    ----------
    params : VehicleParams
    cfg : MpccConfig
        ``cfg.nmpc`` selects the NLP solver; ``qp``, ``sqp_passes`` and ``scaling`` unused.
    residual : callable, optional
        GP residual-mean builder (eq. 3); with ``cfg.gp.enabled`` the default is the GP
        file's mean, and the uncertainty layer tightens the rows (as in the RTI).
    """

    solver_name = "NLP"

    def __init__(self, params: VehicleParams, cfg: MpccConfig, residual: Residual | None = None):
        super().__init__(params, cfg, residual, gp_mean_in_model=True)
        self._problems: dict[int, tuple[object, NmpcProblem, PathSplines]] = {}
        self.sig = np.zeros((cfg.N + 1, self.n_rows))  # slacks of the plan (warm start)

    def problem(self, reference) -> tuple[NmpcProblem, PathSplines]:
        """The NLP of ``reference`` (built once per reference object, a few seconds)."""
        key = id(reference)
        if key not in self._problems:
            path = PathSplines(reference, self.cfg.nmpc.path_spacing_m)
            self._problems[key] = (reference, NmpcProblem(self.params, self.cfg, path, self.residual), path)
        return self._problems[key][1:]

    def reset(self, state6: np.ndarray, reference, u0=(0.0, 0.0)) -> None:
        """Initialise the plan (see the base class) with zero slacks."""
        super().reset(state6, reference, u0)
        self.sig[:] = 0.0

    def _shift(self) -> None:
        super()._shift()
        self.sig[:-1] = self.sig[1:]

    def step(self, state6: np.ndarray, t: float, ctx: Context) -> StepResult:
        """One control step from the measured plant state ``[X, Y, φ, v_x, v_y, ω]``."""
        t_start = time.perf_counter()
        nlp, path = self.problem(ctx.reference)
        errors = self._begin(state6, ctx.reference)
        # eq. (8) along the warm-start trajectory
        _, tight, margin, s_max, gp_ms = self._bounds(ctx, need_frame=False)
        p = np.concatenate([self.xbar[0], self.u_prev, ctx.s_ref, margin, path.offsets(errors[0])])
        z0 = nlp.pack(self.xbar[1:], self.ubar, self.sig)
        ts = time.perf_counter()
        z, status, iters = nlp.solve(z0, p, s_max)
        solve_ms = 1e3 * (time.perf_counter() - ts)
        x, u_plan, sig = nlp.unpack(z)
        u = slack = None
        if status != QpStatus.FAILED and self._admissible(u_plan[0]):
            self.xbar[1:], self.ubar[:], self.sig[:] = x, u_plan, sig
            u, slack = self.ubar[0], np.where(sig > SLACK_FLOOR, sig, 0.0)
        return self._result(t, t_start, status, u, slack, errors, tight, margin,
                            (solve_ms, 0.0, iters, gp_ms), state_cov=ctx.state_cov)
