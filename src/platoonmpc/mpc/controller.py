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

**Rear-end rows within reach** (beyond the paper). Before each QP the rear-end rows
(III-B.3, eq. 13, on the car's own curvilinear position,
:func:`~platoonmpc.mpc.stage.ego_progress`) are evaluated in the QP's own linearised
model at the hardest braking from the plan — D ramped from the applied D to D_min at the
rate bound, steering and v_θ as planned — and a bound this braking cannot meet is raised
to what it reaches: the row then asks for that braking and no more. Without it, the
row's exact penalty (ρ1 = 1000 per metre and stage) bought back centimetres of an
unavoidable violation with whatever else moves the car along the path, i.e. steering: in
a QP of the reliability campaign the plan swerved 0.46 m off centre to lower its rear-end
slack by 0.12 m summed over the horizon (13.60 against 13.72 m with the steering held);
at 25 m/s 15 m behind a stopped car the plan steered up to 0.47 rad, 2.2 m off centre
(tests/mpc/test_controller.py, tests/sim/test_reliability_cases.py). The plan's violation
of the bound as given is still reported as the row's slack; ``counters["rear_within_reach"]``
counts the steps with a raised bound.

Steps 1 and 3, and the lane margin and rear-end bound, are those of every receding-horizon
controller here (:class:`~platoonmpc.mpc.horizon.RecedingHorizonController`).
:meth:`MpccController.step_phases` is the same step in three phases (up to the QP's
build, its solve, the rest), for a world that runs each phase for several cars in turn.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..qp import QpStatus, make_solver
from ..vehicle.params import VehicleParams
from . import _native
from .condensed import CondensedBuilder
from .horizon import Context, RecedingHorizonController, StepResult, run_phases
from .model import NX, Residual
from .problem import MpccProblem
from .stage import P_FRIC, P_GP
from .settings import MpccConfig

__all__ = ["MpccController", "Context", "StepResult"]


class MpccController(RecedingHorizonController):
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
        # with the GP on, its mean enters the QP through the layer's once-per-step
        # linearisation (stage rows P_GP), unless a residual is given to replace it; the
        # shift's model g then lacks it and the GP mean of the new tail is added after the layer
        super().__init__(params, cfg, residual, gp_mean_in_model=False)
        self._gp_rows = cfg.gp.enabled and residual is None
        self.problem = MpccProblem(params, cfg, residual)
        self.solver = make_solver(cfg.qp.backend, self.problem.dims, tol=cfg.qp.tol,
                                  max_iter=cfg.qp.max_iter)
        # condensed back-ends get their QP straight from compiled code (fast path)
        self.condenser = CondensedBuilder(self.problem) if self.solver.condensed else None
        self.last_qp = self.last_solution = None  # the step's last QP and its solution
        # D's fall per stage at the rate bound, for the hardest braking (module notes)
        self._ramp = params.D_rate_max * cfg.Ts * np.arange(1, cfg.N + 1)
        self._D = np.empty(cfg.N + 1)  # the braking's D: applied, then per stage (buffers)
        self._wD = np.empty(cfg.N)
        self._rear_qp = self._rear_ub = self._rear_A = None  # views of _rear_rows
        # the condensed QP's reach check in one native call (mpc/_native.py), if compiled
        lib = _native.load() if self.condenser is not None else None
        self._reach = None if lib is None else _native.Reach(
            lib, self._ramp, params.D_min, float(self.problem.T_du[0]),
            self.problem.P_rows[:-1, 10])

    def _update(self, xbar: np.ndarray, ubar: np.ndarray, x: np.ndarray):
        """The plan moved by the QP's scaled step ``x`` (N+1, 10), as new arrays."""
        if self._glue is not None:  # the lines below in one native call (same roundings)
            xn, un = np.empty_like(xbar), np.empty_like(ubar)
            try:
                self._glue.update(xbar, ubar, x, self.problem.T_xi, xn, un)
                return xn, un
            except (TypeError, ValueError, BufferError):
                pass
        dxi = x * self.problem.T_xi  # the state step in physical units (unscale)
        return xbar + dxi[:, :NX], ubar + dxi[1:, NX:]  # (xbar is all NX states)

    def _braking_steps(self) -> np.ndarray:
        """Scaled steps ω_D (N,) of D for the hardest braking from the plan: D ramped from
        the applied D down to D_min at the rate bound (δ and v_θ as planned: ω = 0).
        The array is overwritten by the next call."""
        D, wD, d_applied = self._D, self._wD, self.u_prev[0]
        np.subtract(d_applied, self._ramp, out=D[1:])
        np.maximum(D[1:], self.params.D_min, out=D[1:])
        D[0] = d_applied
        np.subtract(D[1:], D[:-1], out=wD)
        wD -= self.problem.P_rows[:-1, 10]
        wD /= self.problem.T_du[0]
        return wD

    def _rear_rows(self, qp) -> tuple[np.ndarray, np.ndarray | None]:
        """Views of ``qp``'s rear-end rows: their upper bounds (N+1,) and, condensed, their
        rows of ``A`` (N+1, N·nu) (None: the sparse QP, :meth:`_rear_values` runs its
        recursion); made once per QP object (its arrays are only ever written in place)."""
        if qp is not self._rear_qp:
            N, nu, r = self.cfg.N, 3, self.problem.dims.ng - 1
            if self.condenser is not None:
                self._rear_ub = qp.ubA.reshape(N + 1, qp.row)[:, r]
                self._rear_A = qp.A.reshape(N + 1, qp.row, N * nu)[:, r]
                if self._reach is not None:
                    self._reach.bind(self._rear_A, self._rear_ub, nu)
            else:
                self._rear_ub, self._rear_A = qp.ug[:, -1], None
            self._rear_qp = qp
        return self._rear_ub, self._rear_A

    def _rear_values(self, qp, wD: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """Values (N+1,) of the rear-end rows of ``qp`` (their w-dependent part; the bounds
        hold the rest) at the input steps ``w`` (N, 3), or at steps of D alone ``wD`` (N,)."""
        N, nu = self.cfg.N, 3
        A = self._rear_rows(qp)[1]
        if A is not None:
            return A[:, ::nu] @ wD if w is None else A @ w.ravel()
        if w is None:
            w = np.zeros((N, nu))
            w[:, 0] = wD
        z, out = np.zeros(qp.A.shape[1]), np.empty(N + 1)
        for t in range(N):
            out[t] = qp.C[t, -1] @ z + qp.D[t, -1] @ w[t]
            z = qp.A[t] @ z + qp.B[t] @ w[t] + qp.b[t]
        out[N] = qp.C[N, -1] @ z
        return out

    def _within_reach(self, qp, s_max: np.ndarray) -> np.ndarray | None:
        """Raise each rear-end bound of ``qp`` that the hardest braking cannot meet to what
        it reaches (module notes); returns the bounds as given if one was raised, else None.
        ``s_max`` is the rows' bound of :meth:`_bounds`: without a front car (``NO_FRONT``,
        every row's bound +∞) nothing is raised."""
        if s_max is self._no_front:
            return None
        ub = self._rear_rows(qp)[0]
        if self._reach is not None:  # the lines below in one native call (same numbers)
            if not self._reach(self.u_prev[0]):
                return None
            reach = self._reach.reach
        else:
            reach = self._rear_values(qp, self._braking_steps())
            if not (reach > ub).any():
                return None
        orig = ub.copy()
        np.maximum(ub, reach, out=ub)
        return orig

    def step(self, state6: np.ndarray, t: float, ctx: Context) -> StepResult:
        """One control step from the measured plant state ``[X, Y, φ, v_x, v_y, ω]``."""
        return run_phases(self._phases(state6, t, ctx))

    def step_phases(self, state6: np.ndarray, t: float, ctx: Context):
        """:meth:`step` as a generator that yields after each QP's build and after its
        solve (module notes of :mod:`~platoonmpc.mpc.horizon`); ``timings["step_ms"]``
        counts this controller's phases only. A subclass or an instance with a ``step`` of
        its own runs that in one phase."""
        if type(self).step is not MpccController.step or "step" in vars(self):
            return self.step(state6, t, ctx)
        return (yield from self._phases(state6, t, ctx))

    def _phases(self, state6: np.ndarray, t: float, ctx: Context):
        clock = time.perf_counter
        t_start = clock()
        away = 0.0  # time between the phases, when other controllers run [s]
        cfg, N = self.cfg, self.cfg.N
        errors = self._begin(state6, ctx.reference)
        # eq. (8) along the scheduling trajectory, pre-QP; its frame is the first pass's
        frame0, tight, margin, s_max, gp_ms = self._bounds(ctx, need_frame=True)
        if self._gp_rows:  # the tail's GP mean (eq. 5): velocities only, unused above
            self.xbar[-1, 3:6] += tight.gp_rows[-1, :3]
        if tight is not None:  # the friction rows' margin β σ_ax,t (III-B.4, mpc/stage.py)
            self.problem.P_rows[:, P_FRIC] = tight.friction_margin
        xbar, ubar = self.xbar, self.ubar  # each pass's plan a new array: the step's own
        worst, qp_ms, build_ms, iters, sol = QpStatus.SOLVED, 0.0, 0.0, 0, None
        solver_ms, relaxed = 0.0, 0
        self.solver.advance()  # a new control step: warm starts move one stage
        condenser = self.condenser
        for k in range(cfg.sqp_passes):
            tb = clock()
            frame = frame0 if k == 0 else ctx.reference.frame(xbar[:, 6])
            if self._gp_rows:  # GP mean and Jacobian at this pass's point (eqs. 5–7)
                self.problem.P_rows[:N, P_GP] = tight.gp_rows if k == 0 else \
                    self.gp_layer.mean_rows(xbar, ubar, self.u_prev)
            if condenser is not None:
                qp = condenser.build(xbar, ubar, self.u_prev, frame, ctx.s_ref, margin, s_max)
                orig = self._within_reach(qp, s_max)
                build_ms += 1e3 * (clock() - tb)
                ty = clock()
                yield
                away += clock() - ty
                sol = self.solver.solve_condensed(qp)
            else:
                qp = self.problem.build(xbar, ubar, self.u_prev, frame, ctx.s_ref, margin, s_max)
                orig = self._within_reach(qp, s_max)
                build_ms += 1e3 * (clock() - tb)
                sol = self.solver.solve(qp)
            ty = clock()
            yield
            away += clock() - ty
            qp_ms += sol.solve_ms
            solver_ms += float(sol.info.get("solver_ms", math.nan))
            iters += max(sol.iterations, 0)
            worst = max(worst, sol.status)
            if sol.status != QpStatus.SOLVED:
                break
            slack = sol.slack
            if orig is not None:  # the plan's violation of the bound as given, reported
                relaxed, slack = 1, sol.slack.copy()
                slack[:, -1] = np.maximum(self._rear_values(qp, None, sol.u) - orig, 0.0)
            xbar, ubar = self._update(xbar, ubar, sol.x)
        self.last_qp, self.last_solution = qp, sol
        self.counters["rear_within_reach"] += relaxed
        u = None
        if worst == QpStatus.SOLVED and self._admissible(ubar[0]):
            self.xbar, self.ubar = xbar, ubar
            u = ubar[0]
        else:
            slack = None
        return self._result(t, t_start + away, worst, u, slack, errors, tight, margin,
                            (qp_ms, build_ms, iters, gp_ms), state_cov=ctx.state_cov,
                            qp_solver_ms=solver_ms)
