"""What every receding-horizon MPCC of one car shares, whatever solves its OCP.

:class:`RecedingHorizonController` owns the plan (``xbar`` (N+1, 7), ``ubar`` (N, 3)),
the applied input, the optional GP uncertainty layer and the failure counters, and does
the steps around the optimisation: shift the plan by one stage, inject the measured
state at node 0, turn the :class:`Context` and the GP's
:class:`~platoonmpc.mpc.gp_layer.Tightening` into the lane margin and rear-end bound
(Sections III-B.2, III-B.3), check the first move, fall back on the shifted plan or a
braking command, count soft-row events and build the :class:`StepResult`.

**Recovery.** A failed step applies the last accepted plan's next input ("shifted", as
long as it lasts), then a rate-limited braking command ("brake"). After
``cfg.replan_after`` failed steps in a row (and again after each further as many), or
after a failed step whose plan is not finite, the plan is re-initialised from the
measured state as a constant-speed plan along the path (at rest: an at-rest plan, which
the standstill traction law of the low-speed model keeps at rest) instead of being
shifted, so a controller that lost its plan, or braked to a stop on one, resumes from the
car's real state (counted as ``plan_resets``). Measured (45 failed steps at 10 m/s, as in
tests/mpc/test_low_speed_loops.py): without it the stale plan kept every QP failing for
155 more steps; with it the QPs solve from the first step after the failures.

**Bounded uncertainty.** The GP layer saturates eq. (8) at ``cfg.gp.sigma_max`` per state
(:mod:`~platoonmpc.mpc.gp_layer`); the rear-end margin caps σ_s,ego and σ_s,front at
``cfg.limits.sigma_s_max_m`` (a non-finite σ counts as the cap). Each step's saturated
entries are ``timings["cov_saturations"]``; ``counters["cov_saturations"]`` counts the
steps with any.

**GP trust.** With the GP on, :class:`~platoonmpc.mpc.gp_trust.GpTrust` tests each step
the GP's prediction of the measured (v_x, v_y, ω) made at the step before against its σ
(windowed NIS, χ² bound); while it fails the next steps run on the nominal model with the
variance matched to its innovations (``gp.trust``). ``counters["gp_distrust_steps"]``,
``counters["gp_distrust_episodes"]``; per step ``timings["gp_distrust"]`` (0/1: this step
ran distrusted) and ``timings["gp_nis"]`` (the window's mean NIS).

**Phases.** :meth:`RecedingHorizonController.step_phases` is the step as a generator
that yields between its phases and returns the :class:`StepResult`; :func:`run_lockstep`
runs each phase for a group of controllers before the next phase (their steps do not
interact), which keeps each phase's code warm in the caches — the compiled condensing
alone is ≈ 0.6 MB of machine code. The results are those of :meth:`step` one car after
the other.

Subclasses implement ``step``: the SQP/RTI with QPs
(:class:`~platoonmpc.mpc.controller.MpccController`, in phases) and the NLP solved to
convergence (:class:`~platoonmpc.mpc.nmpc.NmpcController`, one phase).
"""

from __future__ import annotations

import functools
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..codegen import Buffered, compiled
from ..qp import QpStatus
from ..road.centerline import register_frame_size
from ..vehicle.nominal import NominalModel
from ..vehicle.params import VehicleParams
from . import _native
from .gp_layer import GpLayer, Tightening, load_gp
from .gp_trust import GpTrust
from .model import NU, NX, Residual, augmented_step, residual_kind
from .problem import NO_FRONT
from .settings import MpccConfig
from .stage import cruise_speed, n_rows
from .uncertainty import rear_end_margin

log = logging.getLogger(__name__)
_TWO_PI = 2.0 * math.pi
SLACK_EVENT = 1e-4  # a step whose largest soft-row violation exceeds this is counted [row units]


LOCKSTEP_GROUP = 5
"""Controllers whose phases :func:`run_lockstep` interleaves: more keep the code as warm,
but their QP data (≈ 0.3 MB each) then no longer stay in a 2 MB level-2 cache."""


def run_phases(phases):
    """Run a phase generator (:meth:`RecedingHorizonController.step_phases`) to its end;
    its return value."""
    while True:
        try:
            next(phases)
        except StopIteration as done:
            return done.value


def run_lockstep(phases: list, group: int = LOCKSTEP_GROUP) -> list:
    """Run phase generators ``group`` at a time, each phase for all of a group before the
    next phase; their return values, in order."""
    out = [None] * len(phases)
    for lo in range(0, len(phases), group):
        live = range(lo, min(lo + group, len(phases)))
        while live:
            more = []
            for i in live:
                try:
                    next(phases[i])
                    more.append(i)
                except StopIteration as done:
                    out[i] = done.value
            live = more
    return out


def _step_function(params: VehicleParams, Ts: float, n_sub: int, residual: Residual | None,
                   low):
    """The shift's compiled augmented map (:func:`~.model.augmented_step`); without a
    residual kept per process for each configuration (:func:`_compiled_step`)."""
    if residual is not None:
        return compiled(augmented_step(params, Ts, n_sub, residual, low))
    return _compiled_step(params, Ts, n_sub, low)


@functools.lru_cache(maxsize=32)
def _compiled_step(params: VehicleParams, Ts: float, n_sub: int, low):
    """``compiled(augmented_step(params, Ts, n_sub, None, low))``, built once per process
    for each (frozen, hashable) configuration and shared (an immutable CasADi function;
    each controller calls it through its own buffers): building and hashing its code took
    ≈ 25 ms per controller."""
    return compiled(augmented_step(params, Ts, n_sub, None, low))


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
    state_cov : ndarray (6, 6) or None
        Covariance of the measured state handed to :meth:`step` when it is an estimate
        (the car's state estimator's ``P`` block of ``[X, Y, ψ, v_x, v_y, ω]``); the GP
        trust test then counts the estimate's error in its innovations
        (:mod:`~platoonmpc.mpc.gp_trust`). None: the state is measured as configured
        (``gp.initial_std``).
    """

    reference: object
    s_ref: np.ndarray
    front_s: np.ndarray | None = None
    front_sigma: np.ndarray | None = None
    lane_margin: np.ndarray | None = None
    state_cov: np.ndarray | None = None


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
        ``step_ms``, ``qp_ms`` (the QP back-end calls' wall time), ``qp_solver_ms`` (the
        solver's own reported time within them; NaN where a back-end reports none, and for
        the NLP), ``build_ms``, ``gp_ms``; ``qp_iter`` solver iterations;
        ``cov_saturations`` capped covariance / progress-σ entries of this step (0 with the
        GP off unless a front σ was capped); ``gp_distrust`` 1.0 if this step ran with the
        GP distrusted (:mod:`~platoonmpc.mpc.gp_trust`), ``gp_nis`` the trust window's
        mean NIS (NaN with the GP off or before the first sample).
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


class RecedingHorizonController:
    """Plan, GP layer and the steps around the optimisation of one car's MPCC.

    Parameters
    ----------
    params : VehicleParams
        This car's nominal parameters.
    cfg : MpccConfig
    residual : callable or None
        GP residual-mean builder of the shift model ``g`` (eqs. 3, 9, 10); None = nominal.
    gp_mean_in_model : bool
        With ``cfg.gp.enabled`` and no ``residual``, use the GP file's mean (eq. 5) in
        ``g``; otherwise the subclass adds the GP mean itself.

    Attributes
    ----------
    gp_layer : GpLayer or None
        Uncertainty layer (eq. 8) when ``cfg.gp.enabled``; ``gp_file`` its model record.
    residual : callable or None
        The residual of ``g``.
    xbar, ubar : ndarray (N+1, 7), (N, 3)
        The plan (``xbar`` None until the first step); ``u_prev`` the applied input.
    counters : dict
        ``qp_failures``, ``fallback_shifted``, ``fallback_brake``, ``slack_events``,
        ``plan_resets`` (recovery re-initialisations), ``cov_saturations`` (steps with a
        saturated covariance or progress σ), ``gp_distrust_steps``,
        ``gp_distrust_episodes`` (the GP trust test).
    gp_trust : GpTrust or None
        The trust test of the GP (GP on and ``gp.trust.enabled``).
    """

    solver_name = "QP"  # names the optimisation in the log of a failed step

    @property
    def solver_label(self) -> str:
        """The optimiser in a failed step's log: ``QP (osqp)``, ``NLP (ipopt)``."""
        which = self.cfg.qp.backend if self.solver_name == "QP" else self.cfg.nmpc.solver
        return f"{self.solver_name} ({which})"

    def __init__(self, params: VehicleParams, cfg: MpccConfig, residual: Residual | None,
                 gp_mean_in_model: bool):
        self.params, self.cfg = params, cfg
        self.gp_layer = self.gp_file = self.gp_trust = None
        if cfg.gp.enabled:
            gp, self.gp_file = load_gp(cfg.gp, NominalModel(params, cfg.Ts, cfg.n_sub))
            self.gp_layer = GpLayer(params, cfg, gp)
            if cfg.gp.trust.enabled:  # the mean can be switched off iff it comes as rows
                self.gp_trust = GpTrust(cfg, self.gp_layer, residual is None and not gp_mean_in_model)
            if gp_mean_in_model and residual is None:
                residual = gp.mean_expr
        self.residual = residual
        self._g = Buffered(_step_function(params, cfg.Ts, cfg.n_sub, residual, cfg.low_speed))
        # eq. (1)'s cheaper code where the low-speed model is eq. (1) (stage.cruise_speed):
        # the shift's tail state 3.8 → 3.2 µs
        self._g_cruise, self._v_cruise = self._g, math.inf
        if cfg.low_speed is not None:
            self._g_cruise = Buffered(_step_function(params, cfg.Ts, cfg.n_sub, residual, None))
            self._v_cruise = cruise_speed(cfg)
        self._lagged = residual_kind(residual) == "lagged"  # g also takes u_prev
        self._glue = _native.glue()  # the shift in one native call, if compiled
        lim = cfg.limits
        self.u_lb = np.array([params.D_min, -params.delta_max, 0.0])
        self.u_ub = np.array([params.D_max, params.delta_max, lim.v_theta_max])
        self.n_rows = n_rows(cfg)
        register_frame_size(cfg.N + 1)  # the road frame along the plan in one compiled call
        self._no_margin = np.zeros(cfg.N + 1)  # read-only defaults of _bounds
        self._no_front = np.full(cfg.N + 1, NO_FRONT)
        self._no_margin.setflags(write=False)
        self._no_front.setflags(write=False)
        self.xbar: np.ndarray | None = None
        self.u_prev = np.zeros(NU)
        self.fallback_run = 0
        self._held = self.ubar = np.zeros((cfg.N, NU))  # the fallback plan (module notes)
        self._saturated = 0                 # capped σ entries of this step
        self.counters = {"qp_failures": 0, "fallback_shifted": 0, "fallback_brake": 0,
                         "slack_events": 0, "plan_resets": 0, "cov_saturations": 0,
                         "gp_distrust_steps": 0, "gp_distrust_episodes": 0,
                         "rear_within_reach": 0}

    def step_phases(self, state6: np.ndarray, t: float, ctx: Context):
        """:meth:`step` as a generator over its phases (module notes), returning the
        :class:`StepResult`; here one phase, the subclass's ``step``."""
        return self.step(state6, t, ctx)
        yield  # a generator  # noqa: unreachable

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
        x[0, :6], x[0, 6] = state6, s0
        self.xbar = x
        self.fallback_run = 0

    def _begin(self, state6, reference) -> tuple[float, float, float]:
        """Shift the plan (or start one) and inject the measured state; ``(s0, e_c, e_l)``."""
        state6 = np.asarray(state6, dtype=float)
        if self._held is not self.ubar:     # a re-planned failure run: the held plan moves on
            self._held[:-1] = self._held[1:]
        if self.xbar is None:
            self.reset(state6, reference)
            self._held = self.ubar
        elif self.fallback_run and (self.fallback_run % self.cfg.replan_after == 0
                                    or not np.isfinite(self.xbar).all()
                                    or not np.isfinite(self.ubar).all()):
            self._replan(state6, reference)
        else:
            self._shift()
        return self._inject(state6, reference)

    def _replan(self, state6: np.ndarray, reference) -> None:
        """Recovery: a fresh constant-speed (at rest: at-rest) plan from the measured state,
        with the command applied last as its input (module notes); the fallback plan and
        the run of failures are kept."""
        run, held = self.fallback_run, self._held
        if held is self.ubar:               # from now on shifted by _begin, not _shift
            held[:-1] = held[1:]
        last = self.u_prev if np.all(np.isfinite(self.u_prev)) else np.zeros(NU)
        self.reset(state6, reference, u0=(float(last[0]), float(last[1])))
        self.fallback_run, self._held = run, held
        self.counters["plan_resets"] += 1
        log.info("plan re-initialised from the measured state after %d failed steps", run)

    def _shift(self) -> None:
        """Plan one stage on; the new tail state from ``g`` with the last input repeated."""
        if self._glue is not None:  # the shifts and g's inputs in one native call
            g = self._tail_map(self.xbar[-1, 3])  # (x̄_N, x̄_N−1 once shifted)
            try:
                self._glue.shift(self.xbar, self.ubar, *g.inputs)
            except (TypeError, ValueError, BufferError):  # a plan of other arrays: NumPy below
                pass
            else:
                self.xbar[-1] = g.evaluate()[0]
                return
        self.xbar[:-1] = self.xbar[1:]
        self.ubar[:-1] = self.ubar[1:]
        args = (self.xbar[-2], self.ubar[-1]) + ((self.ubar[-2],) if self._lagged else ())
        self.xbar[-1] = self._tail_map(self.xbar[-2, 3])(*args)[0]

    def _tail_map(self, vx: float):
        """The shift's map ``g`` for a tail at speed ``vx``: the cruise map at and above
        the cruise speed, the full one below."""
        return self._g_cruise if vx >= self._v_cruise else self._g

    def _inject(self, state6: np.ndarray, reference) -> tuple[float, float, float]:
        """Measured state at node 0, its progress projected with the plan's as guess."""
        if reference.closed:  # projection wraps into [0, L); the plan's progress does not
            s0, e_c, e_l = reference.project_point(state6[0], state6[1], self.xbar[0, 6])
            L, guess = reference.length, float(self.xbar[0, 6])
            s0 = guess + (s0 - guess + L / 2) % L - L / 2
            phi = reference.heading_point(s0)  # (Φ on the plan's lap, not the wrapped s's)
        else:  # the projection and Φ at it in one call
            s0, e_c, e_l, phi = reference.project_point_heading(state6[0], state6[1],
                                                                self.xbar[0, 6])
        x0 = self.xbar[0]
        psi_plan = float(x0[2])
        x0[:6], x0[6] = state6, s0
        psi = float(state6[2])
        x0[2] = psi = psi + _TWO_PI * round((phi - psi) / _TWO_PI)  # ψ on Φ's branch
        turns = round((psi - psi_plan) / _TWO_PI)
        if turns:  # keep the plan's headings on the same branch as node 0
            self.xbar[1:, 2] += _TWO_PI * turns
        return s0, e_c, e_l

    def _bounds(self, ctx: Context, need_frame: bool):
        """Lane margin and rear-end bound of this step, with the GP layer's tightening.

        Parameters
        ----------
        ctx : Context
        need_frame : bool
            Return the road frame at the plan's progress even with the GP off.

        Returns
        -------
        frame : Frame or None
            Road frame at the plan's progress (the layer's scheduling points).
        tight : Tightening or None
            The layer's outcome along the plan (eq. 8); None with the GP off.
        margin : ndarray (N+1,)
            Δ_lat,t [m]: the larger of the context's and the GP's (III-B.2).
        s_max : ndarray (N+1,)
            Rear-end bound [m] ``s_front − (d_safe + β σ_Δs)`` with σ²_Δs = σ²_s,front +
            σ²_s,ego (eq. 13, independent), or ``NO_FRONT`` (III-B.3).
        gp_ms : float
            Wall time of the layer [ms].
        """
        N, lim = self.cfg.N, self.cfg.limits
        margin = self._no_margin if ctx.lane_margin is None else np.asarray(ctx.lane_margin, float)
        frame = ctx.reference.frame(self.xbar[:, 6]) if need_frame or self.gp_layer is not None else None
        tight: Tightening | None = None
        gp_ms = 0.0
        if self.gp_layer is not None:
            tg = time.perf_counter()
            tight = self.gp_layer(self.xbar, self.ubar, frame, self.u_prev)
            margin = np.maximum(margin, tight.lane_margin_m)
            gp_ms = 1e3 * (time.perf_counter() - tg)
        self._saturated = 0 if tight is None else tight.saturations
        if ctx.front_s is None:
            s_max = self._no_front
        else:
            cap = lim.sigma_s_max_m
            sig_front = 0.0
            if ctx.front_sigma is not None:
                sig_front = np.asarray(ctx.front_sigma, float)
                if not sig_front.max() <= cap:    # a NaN too (it is the max; fmin drops it)
                    self._saturated += int((~(sig_front <= cap)).sum())
                    sig_front = np.fmin(sig_front, cap)
            sig_ego = 0.0 if tight is None else np.fmin(tight.sigma_s, cap)  # (cap > 0)
            s_max = np.asarray(ctx.front_s, float) - rear_end_margin(
                sig_ego, sig_front, lim.beta, lim.d_safe_m)
        return frame, tight, margin, s_max, gp_ms

    def _admissible(self, u: np.ndarray) -> bool:
        """Finite and inside the input box (to round-off)."""
        p, eps = self.params, 1e-6
        D, delta, v_theta = u.tolist()  # Python floats of the same values
        return (math.isfinite(D + delta + v_theta) and p.D_min - eps <= D <= p.D_max + eps
                and abs(delta) <= p.delta_max + eps)

    def _fallback(self) -> tuple[str, np.ndarray]:
        """The last accepted plan, shifted, while it lasts; then a rate-limited braking command."""
        self.fallback_run += 1
        held = self._held[0]                # shifted once per failed step
        if self.fallback_run < self.cfg.N and np.all(np.isfinite(held)):
            self.counters["fallback_shifted"] += 1
            return "shifted", np.clip(held, self.u_lb, self.u_ub)
        self.counters["fallback_brake"] += 1
        p, Ts = self.params, self.cfg.Ts
        prev = self.u_prev if np.all(np.isfinite(self.u_prev)) else np.zeros(NU)
        D = max(self.cfg.brake_D, prev[0] - p.D_rate_max * Ts)
        return "brake", np.array([D, np.clip(prev[1], -p.delta_max, p.delta_max), 0.0])

    def _result(self, t: float, t_start: float, status: QpStatus, u, slack, errors,
                tight: Tightening | None, margin: np.ndarray, times,
                state_cov: np.ndarray | None = None,
                qp_solver_ms: float = math.nan) -> StepResult:
        """Apply ``u`` (None: the optimisation failed, fall back) and report the step.

        Parameters
        ----------
        t, t_start : float
            Simulation time [s] (for the log) and the step's ``perf_counter`` start [s].
        status : QpStatus
            Worst status of the step's optimisations.
        u, slack : ndarray (3,), ndarray (N+1, n_rows) or None
            First move and soft-row violations of the accepted plan; None if rejected.
        errors : tuple
            ``(s0, e_c, e_l)`` of :meth:`_inject`.
        tight, margin
            As returned by :meth:`_bounds`.
        times : tuple
            ``(qp_ms, build_ms, qp_iter, gp_ms)``.
        qp_solver_ms : float
            The solver's own time in this step's QPs [ms] (NaN: not reported).
        """
        fallback = ""
        if u is None:
            self.counters["qp_failures"] += 1
            fallback, u = self._fallback()
            slack = np.zeros((self.cfg.N + 1, self.n_rows))
            log.warning("t=%.2f s: %s status %s, fallback %s", t, self.solver_label,
                        status.name, fallback)
        else:
            self.fallback_run = 0
            self._held = self.ubar                # shifted with the plan by _shift
        slack_max = float(slack.max()) if slack.size else 0.0
        if slack_max > SLACK_EVENT:
            self.counters["slack_events"] += 1
            log.info("t=%.2f s: soft constraints active, max slack %.3g", t, slack_max)
        self.u_prev = u.copy()
        qp_ms, build_ms, iters, gp_ms = times
        if self._saturated:
            self.counters["cov_saturations"] += 1
        distrust, nis = 0.0, math.nan
        if self.gp_trust is not None and tight is not None:   # the GP trust test (gp_trust.py)
            x0, tr = self.xbar[0], self.gp_trust
            distrust = float(tr.update(t, x0[3:6], tight, None if fallback else self.xbar[1, 3:6],
                                       u, float(x0[3]), state_cov=state_cov))
            nis = tr.window.mean
            self.counters["gp_distrust_steps"] = tr.distrust_steps
            self.counters["gp_distrust_episodes"] = tr.episodes
        timings = {"step_ms": 1e3 * (time.perf_counter() - t_start), "qp_ms": qp_ms,
                   "qp_solver_ms": qp_solver_ms, "build_ms": build_ms, "qp_iter": iters, "gp_ms": gp_ms,
                   "cov_saturations": self._saturated, "gp_distrust": distrust, "gp_nis": nis}
        cov = gap = None
        if tight is not None:
            cov = np.zeros((self.cfg.N + 1, NX, NX))
            cov[:, :6, :6], cov[:, 6, 6] = tight.Sigma, tight.sigma_s**2
            gap = self.cfg.limits.beta * tight.sigma_s
        return StepResult(command=u[:2].copy(), u=u.copy(), x_pred=self.xbar.copy(),
                          u_pred=self.ubar.copy(), qp_status=QpStatus(status), fallback=fallback,
                          slack=slack, slack_max=slack_max, s0=errors[0], e_c=errors[1],
                          e_l=errors[2], timings=timings, cov_pred=cov,
                          lane_margin=None if tight is None else margin, gap_margin=gap)
