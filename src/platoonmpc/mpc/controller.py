"""The SQP/RTI MPCC controller of one car (Section III-A, "GPR-SQP-MPCC").

Each :meth:`MpccController.step`:

1. shifts the previous plan by one stage, injects the measured state at node 0 (its
   progress from projecting the position onto the active reference, warm-started from
   the previous s) and repeats the last input at the tail;
2. for each SQP pass, re-evaluates all nonlinear terms along the trajectory in one
   compiled call (:class:`~platoonmpc.mpc.problem.MpccProblem`), solves the sparse QP
   (eq. 11) through the :mod:`platoonmpc.qp` interface and adds the step;
3. applies only the first move. A failed QP never yields a NaN or out-of-bounds command:
   the shifted previous plan is used instead (then a safe braking command once it is
   exhausted); the event is counted and logged.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ..qp import QpStatus, make_solver
from ..vehicle.params import VehicleParams
from ..vehicle.nominal import NominalModel
from .gp_layer import GpLayer, load_gp
from .condensed import CondensedBuilder
from .model import NU, NX, Residual, augmented_step, residual_kind
from .problem import NO_FRONT, MpccProblem
from .stage import P_GP
from .settings import MpccConfig

log = logging.getLogger(__name__)


@dataclass
class Context:
    """What the world tells the controller at one step (all arrays over N+1 nodes).

    Attributes
    ----------
    reference : Centerline
        Active road reference; its corridor is the lane the car must stay in. May be
        replaced between steps (lane change).
    s_ref : ndarray (N+1,)
        Progress reference [m] (speed profile for one car, eq. (2) in a platoon).
    front_s, front_sigma : ndarray (N+1,) or None
        Front car's predicted progress mean [m] and σ_Δs [m] on ``reference``; None = no
        front car (rear-end row inactive).
    lane_margin : ndarray (N+1,) or None
        Lateral tightening Δ_lat,t [m] of the lane slab (III-B.2); None = 0.
    """

    reference: object
    s_ref: np.ndarray
    front_s: np.ndarray | None = None
    front_sigma: np.ndarray | None = None
    lane_margin: np.ndarray | None = None


@dataclass
class StepResult:
    """Outcome of one control step.

    Attributes
    ----------
    command : ndarray (2,)
        Plant input ``[D, δ]`` to apply now.
    u : ndarray (3,)
        Full first move ``[D, δ, v_θ]``.
    x_pred, u_pred : ndarray (N+1, 7), (N, 3)
        Predicted mean trajectory (to broadcast).
    cov_pred : ndarray (N+1, 7, 7) or None
        Predicted covariance (GP on): Σ_x,t of eq. (8) in the [X … ω] block; entry
        (s, s) holds σ²_s,ego of eq. (13) (no cross terms: s is the MPCC's virtual state).
    lane_margin, gap_margin : ndarray (N+1,) or None
        GP on: lane margin Δ_lat,t [m] applied (max with the context's) and the ego part
        β σ_s,ego,t [m] of the rear-end margin.
    qp_status : QpStatus
        Worst status of this step's QPs.
    fallback : str
        ``""`` (QP plan used), ``"shifted"`` or ``"brake"``.
    slack : ndarray (N+1, n_rows)
        Soft-row violations of the applied plan; ``slack_max`` their maximum.
    s0, e_c, e_l : float
        Progress [m] of the measured car and its contouring/lag errors [m].
    timings : dict
        ``step_ms``, ``qp_ms``, ``build_ms``; ``qp_iter`` HPIPM iterations.
    """

    command: np.ndarray
    u: np.ndarray
    x_pred: np.ndarray
    u_pred: np.ndarray
    qp_status: QpStatus
    fallback: str
    slack: np.ndarray
    slack_max: float
    s0: float
    e_c: float
    e_l: float
    timings: dict = field(default_factory=dict)
    cov_pred: np.ndarray | None = None
    lane_margin: np.ndarray | None = None
    gap_margin: np.ndarray | None = None


class MpccController:
    """SQP-MPCC of one car; configuration in the constructor, state in the plan.

    Parameters
    ----------
    params : VehicleParams
        This car's nominal parameters.
    cfg : MpccConfig
    residual : callable, optional
        GP residual-mean builder ``residual(z) -> 3×1 SX`` (eq. 3; its z per
        :func:`~platoonmpc.mpc.model.residual_kind`). With ``cfg.gp.enabled``
        the default is the mean of the GP file ``cfg.gp.model`` (eq. 5), and the
        uncertainty layer (:class:`~platoonmpc.mpc.gp_layer.GpLayer`) tightens the lane
        and rear-end rows before each QP; with it disabled the controller is nominal.
    """

    def __init__(self, params: VehicleParams, cfg: MpccConfig, residual: Residual | None = None):
        self.params, self.cfg = params, cfg
        self.gp_layer = self.gp_file = None
        # with the GP on, its mean enters the QP through the layer's once-per-step
        # linearisation (stage rows P_GP), unless a residual is given to replace it
        self._gp_rows = cfg.gp.enabled and residual is None
        self.problem = MpccProblem(params, cfg, residual)
        if cfg.gp.enabled:
            gp, self.gp_file = load_gp(cfg.gp, NominalModel(params, cfg.Ts, cfg.n_sub))
            self.gp_layer = GpLayer(params, cfg, gp)
        self.solver = make_solver(cfg.qp.backend, self.problem.dims, tol=cfg.qp.tol,
                                  max_iter=cfg.qp.max_iter)
        # condensed back-ends get their QP straight from compiled code (fast path)
        self.condenser = CondensedBuilder(self.problem) if self.solver.condensed else None
        # the shift's model; with GP rows the GP mean of the new tail is added after the layer
        self._g = augmented_step(params, cfg.Ts, cfg.n_sub, residual)
        self._lagged = residual_kind(residual) == "lagged"  # g also takes u_prev
        self.xbar: np.ndarray | None = None
        self.ubar = np.zeros((cfg.N, NU))
        self.u_prev = np.zeros(NU)
        self.fallback_run = 0
        self.counters = {"qp_failures": 0, "fallback_shifted": 0, "fallback_brake": 0, "slack_events": 0}
        self.last_qp = None

    def reset(self, state6: np.ndarray, reference, u0=(0.0, 0.0)) -> None:
        """Initialise the plan from a measured state: constant speed along the path."""
        N, Ts = self.cfg.N, self.cfg.Ts
        s0 = float(reference.project(np.asarray(state6[:2])[None, :]).s[0])
        vx = max(float(state6[3]), 0.0)
        self.u_prev = np.array([u0[0], u0[1], vx])
        self.ubar = np.tile(self.u_prev, (N, 1))
        s = s0 + vx * Ts * np.arange(N + 1)
        fr = reference.frame(s)
        x = np.zeros((N + 1, NX))
        x[:, :2], x[:, 2], x[:, 3], x[:, 6] = fr.xy, fr.heading, vx, s
        x[0, :6] = state6
        x[0, 6] = s0
        self.xbar = x
        self.fallback_run = 0

    def _shift(self) -> None:
        self.xbar[:-1] = self.xbar[1:]
        self.ubar[:-1] = self.ubar[1:]
        args = (self.xbar[-2], self.ubar[-1]) + ((self.ubar[-2],) if self._lagged else ())
        self.xbar[-1] = np.asarray(self._g(*args)).ravel()

    def _inject(self, state6: np.ndarray, reference) -> tuple[float, float, float]:
        fr = reference.project(np.asarray(state6[:2])[None, :], s_guess=np.array([self.xbar[0, 6]]))
        s0 = float(fr.s[0])
        if reference.closed:  # projection wraps into [0, L); the plan's progress does not
            L, guess = reference.length, float(self.xbar[0, 6])
            s0 = guess + (s0 - guess + L / 2) % L - L / 2
        x0 = np.empty(NX)
        x0[:6], x0[6] = state6, s0
        phi = float(reference.heading(np.array([s0]))[0])
        x0[2] += 2 * np.pi * np.round((phi - x0[2]) / (2 * np.pi))  # ψ on Φ's branch
        # keep the plan's headings on the same branch as node 0
        self.xbar[1:, 2] += 2 * np.pi * np.round((x0[2] - self.xbar[0, 2]) / (2 * np.pi))
        self.xbar[0] = x0
        return s0, float(fr.e_c[0]), float(fr.e_l[0])

    def step(self, state6: np.ndarray, t: float, ctx: Context) -> StepResult:
        """One control step from the measured plant state ``[X, Y, φ, v_x, v_y, ω]``."""
        t_start = time.perf_counter()
        cfg, N = self.cfg, self.cfg.N
        state6 = np.asarray(state6, dtype=float)
        if self.xbar is None:
            self.reset(state6, ctx.reference)
        else:
            self._shift()
        s0, e_c, e_l = self._inject(state6, ctx.reference)
        margin = np.zeros(N + 1) if ctx.lane_margin is None else np.asarray(ctx.lane_margin, float)
        tight, gp_ms = None, 0.0
        frame0 = ctx.reference.frame(self.xbar[:, 6])    # also the first pass's
        if self.gp_layer is not None:  # eq. (8) along the scheduling trajectory, pre-QP
            tg = time.perf_counter()
            tight = self.gp_layer(self.xbar, self.ubar, frame0, self.u_prev)
            if self._gp_rows:  # the tail's GP mean (eq. 5): velocities only, unused above
                self.xbar[-1, 3:6] += tight.gp_rows[-1, :3]
            margin = np.maximum(margin, tight.lane_margin_m)
            gp_ms = 1e3 * (time.perf_counter() - tg)
        if ctx.front_s is None:
            s_max = np.full(N + 1, NO_FRONT)
        else:
            sig = np.zeros(N + 1) if ctx.front_sigma is None else np.asarray(ctx.front_sigma, float)
            if tight is not None:  # σ²_Δs = σ²_s,front + σ²_s,ego (independent)
                sig = np.hypot(sig, tight.sigma_s)
            s_max = np.asarray(ctx.front_s, float) - (cfg.limits.d_safe_m + cfg.limits.beta * sig)
        xbar, ubar = self.xbar.copy(), self.ubar.copy()
        worst, qp_ms, build_ms, iters, sol = QpStatus.SOLVED, 0.0, 0.0, 0, None
        for k in range(cfg.sqp_passes):
            tb = time.perf_counter()
            frame = frame0 if k == 0 else ctx.reference.frame(xbar[:, 6])
            if self._gp_rows:  # GP mean and Jacobian at this pass's point (eqs. 5–7)
                self.problem.P_rows[:N, P_GP] = tight.gp_rows if k == 0 else \
                    self.gp_layer.mean_rows(xbar, ubar, self.u_prev)
            if self.condenser is not None:
                qp = self.condenser.build(xbar, ubar, self.u_prev, frame, ctx.s_ref, margin, s_max)
                build_ms += 1e3 * (time.perf_counter() - tb)
                sol = self.solver.solve_condensed(qp)
            else:
                qp = self.problem.build(xbar, ubar, self.u_prev, frame, ctx.s_ref, margin, s_max)
                build_ms += 1e3 * (time.perf_counter() - tb)
                sol = self.solver.solve(qp)
            qp_ms += sol.solve_ms
            iters += max(sol.iterations, 0)
            worst = max(worst, sol.status)
            if sol.status != QpStatus.SOLVED:
                break
            dxi, ddw = self.problem.unscale(sol.x, sol.u)
            xbar[:, :NX] += dxi[:, :NX]
            ubar += dxi[1:, NX:]
        self.last_qp = qp
        u = ubar[0] if worst == QpStatus.SOLVED else None
        fallback = ""
        if u is not None and not self._admissible(u):
            u = None
        if u is None:
            self.counters["qp_failures"] += 1
            fallback, u = self._fallback()
            slack = np.zeros((N + 1, self.problem.dims.ng))
            log.warning("t=%.2f s: QP status %s, fallback %s", t, worst.name, fallback)
        else:
            self.xbar, self.ubar = xbar, ubar
            self.fallback_run = 0
            slack = sol.slack
        slack_max = float(slack.max()) if slack.size else 0.0
        if slack_max > 1e-4:
            self.counters["slack_events"] += 1
            log.info("t=%.2f s: soft constraints active, max slack %.3g", t, slack_max)
        self.u_prev = u.copy()
        timings = {"step_ms": 1e3 * (time.perf_counter() - t_start), "qp_ms": qp_ms,
                   "build_ms": build_ms, "qp_iter": iters, "gp_ms": gp_ms}
        cov = None
        if tight is not None:
            cov = np.zeros((N + 1, NX, NX))
            cov[:, :6, :6], cov[:, 6, 6] = tight.Sigma, tight.sigma_s**2
        return StepResult(command=u[:2].copy(), u=u.copy(), x_pred=self.xbar.copy(),
                          u_pred=self.ubar.copy(), qp_status=QpStatus(worst), fallback=fallback,
                          slack=slack, slack_max=slack_max, s0=s0, e_c=e_c, e_l=e_l,
                          timings=timings, cov_pred=cov,
                          lane_margin=None if tight is None else margin,
                          gap_margin=None if tight is None else cfg.limits.beta * tight.sigma_s)

    def _admissible(self, u: np.ndarray) -> bool:
        p, eps = self.params, 1e-6
        return bool(np.all(np.isfinite(u)) and p.D_min - eps <= u[0] <= p.D_max + eps
                    and abs(u[1]) <= p.delta_max + eps)

    def _fallback(self) -> tuple[str, np.ndarray]:
        """Shifted previous plan while it lasts, then a rate-limited braking command."""
        self.fallback_run += 1
        if self.fallback_run < self.cfg.N and np.all(np.isfinite(self.ubar[0])):
            self.counters["fallback_shifted"] += 1
            return "shifted", np.clip(self.ubar[0], self.problem.xi_lb[7:], self.problem.xi_ub[7:])
        self.counters["fallback_brake"] += 1
        p, Ts = self.params, self.cfg.Ts
        prev = self.u_prev if np.all(np.isfinite(self.u_prev)) else np.zeros(NU)
        D = max(self.cfg.brake_D, prev[0] - p.D_rate_max * Ts)
        return "brake", np.array([D, np.clip(prev[1], -p.delta_max, p.delta_max), 0.0])
