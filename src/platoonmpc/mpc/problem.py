"""Filling the OCP-QP (eq. 11) from the SQP trajectory and the step context.

:class:`MpccProblem` owns the compiled stage map (:class:`~platoonmpc.mpc.stage.StageData`),
one pre-allocated :class:`~platoonmpc.qp.ocp.OcpQp` and the constant blocks (input
weights, boxes). :meth:`MpccProblem.build` writes one QP with a single compiled call for
all stages plus vectorised NumPy; no loop over stages.
"""

from __future__ import annotations

import numpy as np

from ..qp.ocp import OcpQp
from ..vehicle.params import VehicleParams
from . import _native, stage as st
from .model import NU, NX, Residual
from .settings import MpccConfig

NO_FRONT = np.inf  # s_max of the rear-end row when there is no front car [m]


class MpccProblem:
    """Scaled step-form QP of the MPCC around a trajectory (Sections III-A, III-B).

    Parameters
    ----------
    params : VehicleParams
    cfg : MpccConfig
    residual : callable, optional
        GP residual-mean builder (eq. 3); None = nominal model.
    """

    def __init__(self, params: VehicleParams, cfg: MpccConfig, residual: Residual | None = None):
        self.cfg, self.params = cfg, params
        self.stage = st.stage_data(params, cfg, residual)
        self.dims = self.stage.dims
        self.qp = OcpQp(self.dims)
        N = cfg.N
        self.T_xi = np.array(cfg.scaling.T_x + cfg.scaling.T_u)
        self.T_du = np.array(cfg.scaling.T_du)
        S = np.array(cfg.weights.S)
        self.qp.R[:] = np.diag(2 * S * self.T_du**2)
        self._S2 = 2 * S * self.T_du
        lim = cfg.limits
        lb = np.full(NX + NU, -np.inf)
        ub = np.full(NX + NU, np.inf)
        lb[3], ub[3] = lim.v_x
        lb[7:], ub[7:] = (params.D_min, -params.delta_max, 0.0), (params.D_max, params.delta_max, lim.v_theta_max)
        self.xi_lb, self.xi_ub = lb, ub
        du = np.array([params.D_rate_max * cfg.Ts, params.delta_rate_max * cfg.Ts, lim.dv_theta_max])
        self.du_lb, self.du_ub = -du, du
        soft = cfg.soft
        nf = lim.friction_facets
        rho = np.array([soft.lane] + [soft.friction] * nf + [soft.rear])
        self.qp.rho1[:], self.qp.rho2[:] = rho[:, 0], rho[:, 1]
        self.P_rows = np.zeros((N + 1, st.NP))  # one row per stage (CasADi's column-major P)
        self._P = self.P_rows.T
        self._u_ext = self._P[7:10].T  # u_{t−1}, t = 0..N (fill's return value)
        self._glue = _native.glue()  # fill's assignments in one native call, if compiled
        self._P[st.P_WF] = 1.0  # constant rows: the terminal weight factor, Δu_N = 0
        self._P[st.P_WF, -1] = cfg.weights.terminal_factor
        self.last_blocks: dict[str, np.ndarray] = {}

    def build(self, xbar: np.ndarray, ubar: np.ndarray, u_prev: np.ndarray, frame,
              s_ref: np.ndarray, lane_margin: np.ndarray, s_max: np.ndarray) -> OcpQp:
        """Write the QP around ``(xbar, ubar)``; returns the (reused) :class:`OcpQp`.

        Parameters
        ----------
        xbar : (N+1, 7) state trajectory, ``xbar[0]`` the measured state.
        ubar : (N, 3) input trajectory; ``u_prev`` (3,) the input applied last step.
        frame : road ``PathFrame`` at ``xbar[:, 6]`` (N+1 points).
        s_ref : (N+1,) progress reference [m]; lane_margin : (N+1,) Δ_lat [m];
        s_max : (N+1,) rear-end bound ``s_front − d_safe − β σ`` [m] (NO_FRONT if none).
        """
        P, N, qp = self._P, self.cfg.N, self.qp
        uext = self.fill(xbar, ubar, u_prev, frame, s_ref, lane_margin, s_max)
        # the arc model is centred on the frame's s (clamped at open ends): keep s̄ there
        blocks = self.stage.evaluate(P)
        self.last_blocks = blocks
        qp.A[:], qp.B[:], qp.b[:] = blocks["A"][:N], blocks["B"][:N], blocks["b"][:N]
        qp.Q[:], qp.q[:] = blocks["Q"], blocks["q"]
        qp.C[:], qp.D[:] = blocks["C"], blocks["D"][:N]
        qp.lg[:], qp.ug[:] = blocks["lg"], blocks["ug"]
        dw = P[10:13, :N].T
        qp.r[:] = self._S2 * dw
        xi = np.hstack([xbar, uext])
        qp.lbx[:] = (self.xi_lb - xi) / self.T_xi
        qp.ubx[:] = (self.xi_ub - xi) / self.T_xi
        qp.lbu[:] = (self.du_lb - dw) / self.T_du
        qp.ubu[:] = (self.du_ub - dw) / self.T_du
        qp.x0[:] = 0.0
        return qp

    def fill(self, xbar: np.ndarray, ubar: np.ndarray, u_prev: np.ndarray, frame,
             s_ref: np.ndarray, lane_margin: np.ndarray, s_max: np.ndarray) -> np.ndarray:
        """Write the stage parameters (``P_rows``) of :meth:`build`; returns ``u_{t−1}``, (N+1, 3).

        The assignments below run in one native call (:func:`~platoonmpc.mpc._native.glue`,
        the same copies and differences) where it is compiled and the arguments are float
        arrays of the stated shapes; anything else (a list, another dtype) takes NumPy's
        conversions below.
        """
        if self._glue is not None:
            try:
                self._glue.fill(self.P_rows, xbar, ubar, u_prev, frame.columns(), s_ref,
                                lane_margin, s_max)
                return self._u_ext
            except (TypeError, ValueError, BufferError):
                pass
        P, N = self._P, self.cfg.N
        P[0:7] = xbar.T
        P[7:10, 0] = u_prev  # u_{t-1}, t = 0..N
        P[7:10, 1:] = ubar.T
        np.subtract(P[7:10, 1:], P[7:10, :N], out=P[10:13, :N])  # Δu_t (P[10:13, N] = 0)
        P[13:20, :N] = xbar[1:].T
        self.P_rows[:, st.P_FRAME] = frame.columns()  # s, r0, Φ0, κ, p_L, p_R
        P[st.P_SREF] = s_ref
        P[st.P_MARGIN] = lane_margin
        P[st.P_SMAX] = s_max
        return self._u_ext

    def unscale(self, zx: np.ndarray, zu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Steps ``(δξ, δΔu)`` in physical units from the scaled QP solution."""
        return zx * self.T_xi, zu * self.T_du
