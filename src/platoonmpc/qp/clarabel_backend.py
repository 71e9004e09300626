"""Clarabel back-end: an independent assembly of the same OCP-QP (reference solver).

Built densely with NumPy and handed to Clarabel as sparse CSC; meant for validation and
recorded-QP tests, not for the hot path. Variables ``[x_0..x_N, u_0..u_{N−1}, σ]`` with
one slack per soft row and stage; infinite bounds are dropped.
"""

from __future__ import annotations

import time

import clarabel
import numpy as np
from scipy import sparse

from .base import QpSolver
from .hpipm import soft_violation
from .ocp import OcpQp, QpSolution, QpStatus


class ClarabelSolver(QpSolver):
    """Interior-point conic solver Clarabel on the stacked sparse QP."""

    name = "clarabel"

    def solve(self, qp: OcpQp) -> QpSolution:
        """Solve ``qp``; see :class:`~platoonmpc.qp.base.QpSolver`."""
        t0 = time.perf_counter()
        d = self.dims
        N, nx, nu, ng = d.N, d.nx, d.nu, d.ng
        soft = np.flatnonzero(d.soft)
        ns = soft.size
        nX, nU = (N + 1) * nx, N * nu
        nv = nX + nU + (N + 1) * ns
        xi = lambda k: slice(k * nx, (k + 1) * nx)  # noqa: E731
        ui = lambda k: slice(nX + k * nu, nX + (k + 1) * nu)  # noqa: E731
        si = lambda k: slice(nX + nU + k * ns, nX + nU + (k + 1) * ns)  # noqa: E731
        P = np.zeros((nv, nv))
        c = np.zeros(nv)
        for k in range(N + 1):
            P[xi(k), xi(k)] = qp.Q[k]
            c[xi(k)] = qp.q[k]
            P[si(k), si(k)] = np.diag(qp.rho2[k, soft])
            c[si(k)] = qp.rho1[k, soft]
            if k < N:
                P[ui(k), ui(k)] = qp.R[k]
                P[ui(k), xi(k)] = qp.S[k]
                P[xi(k), ui(k)] = qp.S[k].T
                c[ui(k)] = qp.r[k]
        eq_rows, eq_rhs, in_rows, in_rhs = [], [], [], []

        def row(entries):
            r = np.zeros(nv)
            for sl, val in entries:
                r[sl] += val
            return r

        for i in range(nx):
            eq_rows.append(row([(i, 1.0)]))
            eq_rhs.append(qp.x0[i])
        for k in range(N):
            M = np.zeros((nx, nv))
            M[:, xi(k)], M[:, ui(k)], M[:, xi(k + 1)] = qp.A[k], qp.B[k], -np.eye(nx)
            eq_rows.extend(M)
            eq_rhs.extend(-qp.b[k])

        def ineq(M, ub):  # M z <= ub, finite rows only
            keep = np.isfinite(ub)
            in_rows.extend(M[keep])
            in_rhs.extend(ub[keep])

        for k in range(N + 1):
            Ix = np.zeros((nx, nv)); Ix[:, xi(k)] = np.eye(nx)
            if k > 0:
                ineq(Ix, qp.ubx[k]); ineq(-Ix, -qp.lbx[k])
            if k < N:
                Iu = np.zeros((nu, nv)); Iu[:, ui(k)] = np.eye(nu)
                ineq(Iu, qp.ubu[k]); ineq(-Iu, -qp.lbu[k])
            G = np.zeros((ng, nv)); G[:, xi(k)] = qp.C[k]
            if k < N:
                G[:, ui(k)] = qp.D[k]
            Sg = np.zeros((ng, nv)); Sg[soft, si(k).start + np.arange(ns)] = 1.0
            ineq(G - Sg, qp.ug[k]); ineq(-G - Sg, -qp.lg[k])
            Is = np.zeros((ns, nv)); Is[:, si(k)] = -np.eye(ns)
            ineq(Is, np.zeros(ns))
        A = sparse.csc_matrix(np.vstack(eq_rows + in_rows))
        b = np.concatenate([eq_rhs, in_rhs])
        cones = [clarabel.ZeroConeT(len(eq_rhs)), clarabel.NonnegativeConeT(len(in_rhs))]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.max_iter = max(self.max_iter, 100)
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = self.tol
        sol = clarabel.DefaultSolver(sparse.triu(sparse.csc_matrix(P)).tocsc(), c, A, b, cones, settings).solve()
        z = np.asarray(sol.x)
        status = {"Solved": QpStatus.SOLVED, "AlmostSolved": QpStatus.INACCURATE}.get(
            str(sol.status), QpStatus.FAILED)
        x, u = z[:nX].reshape(N + 1, nx), z[nX:nX + nU].reshape(N, nu)
        return QpSolution(x, u, soft_violation(qp, x, u), status, int(sol.iterations),
                          1e3 * (time.perf_counter() - t0), {"status": str(sol.status)})
