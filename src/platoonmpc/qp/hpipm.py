"""HPIPM back-end through CasADi's ``conic`` interface with the OCP structure given.

The sparse multiple-shooting QP (paper eq. 11) is assembled here, not in the controller:
the structural pattern of H and of the constraint matrix is built once from
:class:`~platoonmpc.qp.ocp.OcpDims`, together with index maps from the stage-wise arrays
of :class:`~platoonmpc.qp.ocp.OcpQp` to the non-zeros. Each solve then costs a handful of
NumPy fancy-indexing gathers and one ``DM(sparsity, nonzeros)`` per matrix.

Soft rows (CasADi does not interface HPIPM's own slacks) become extra stage inputs
``σ >= 0`` with cost ``ρ1 σ + ½ ρ2 σ²`` and two HPIPM rows ``g + σ >= lg``,
``g − σ <= ug``. CasADi's HPIPM interface requires ``nu_N = 0``, so the rows of the
terminal stage are written on stage N−1 through the dynamics,
``C_N x_N = C_N A_{N−1} x_{N−1} + C_N B_{N−1} u_{N−1} + C_N b_{N−1}`` (exact), and their
slacks are inputs of stage N−1.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .base import QpSolver
from .ocp import OcpDims, OcpQp, QpSolution, QpStatus

_HPIPM_STATUS = {0: QpStatus.SOLVED, 1: QpStatus.INACCURATE, 2: QpStatus.INACCURATE}


class _Triplets:
    """Collects (row, col, source-index) triplets and orders them as CasADi CCS."""

    def __init__(self):
        self.rows, self.cols, self.src = [], [], []

    def block(self, r0: int, c0: int, pattern: np.ndarray, src0: int, stride: int, cstride: int = 1):
        """Block entries whose element (i, j) is source ``src0 + i*stride + j*cstride``."""
        i, j = np.nonzero(pattern)
        self.rows.append(r0 + i)
        self.cols.append(c0 + j)
        self.src.append(src0 + i * stride + j * cstride)

    def entries(self, rows, cols, src):
        self.rows.append(np.atleast_1d(rows))
        self.cols.append(np.atleast_1d(cols))
        self.src.append(np.atleast_1d(src))

    def build(self, nrow: int, ncol: int) -> tuple[ca.Sparsity, np.ndarray]:
        rows, cols, src = (np.concatenate(v).astype(np.int64) for v in (self.rows, self.cols, self.src))
        order = np.lexsort((rows, cols))
        rows, cols, src = rows[order], cols[order], src[order]
        if np.any((np.diff(rows) == 0) & (np.diff(cols) == 0)):
            raise ValueError("duplicate entries in QP structure")
        sp = ca.Sparsity.triplet(nrow, ncol, rows.tolist(), cols.tolist())
        return sp, src


class HpipmSolver(QpSolver):
    """Sparse OCP-QP solved by HPIPM (interior point, Riccati recursion).

    Parameters
    ----------
    dims : OcpDims
    tol : float
        ``res_g_max = res_b_max = res_d_max = res_m_max`` (the defaults are too loose
        and leave many QPs at the iteration limit).
    max_iter : int
    mode : str
        HPIPM mode (``speed_abs``, ``speed``, ``balance``, ``robust``).
    """

    name = "hpipm"

    def __init__(self, dims: OcpDims, tol: float = 1e-6, max_iter: int = 50, mode: str = "balance"):
        super().__init__(dims, tol, max_iter)
        N, nx, nu, ng = dims.N, dims.nx, dims.nu, dims.ng
        soft = np.flatnonzero(dims.soft)
        ns = soft.size
        pos = np.full(ng, -1)
        pos[soft] = np.arange(ns)
        nsig = [ns] * N
        nsig[N - 1] += ns
        # variable offsets
        xo, uo, so = np.zeros(N + 1, int), np.zeros(N, int), np.zeros(N, int)
        off = 0
        for k in range(N):
            xo[k], uo[k], so[k] = off, off + nx, off + nx + nu
            off += nx + nu + nsig[k]
        xo[N] = off
        nv = off + nx
        # source vector offsets (matrices)
        sizes = {"A": N * nx * nx, "B": N * nx * nu, "Q": (N + 1) * nx * nx, "S": N * nu * nx,
                 "R": N * nu * nu, "C": N * ng * nx, "D": N * ng * nu, "CA": ng * nx, "CB": ng * nu,
                 "rho2": (N + 1) * ng, "one": 1, "mone": 1}
        o, acc = {}, 0
        for key, size in sizes.items():
            o[key], acc = acc, acc + size
        self._mo, self._msrc = o, np.zeros(acc)
        self._msrc[o["one"]], self._msrc[o["mone"]] = 1.0, -1.0
        pat = {k: dims.block_pattern(k) for k in "ABQSRCD"}
        pQ = pat["Q"] | pat["Q"].T
        pCA = (pat["C"].astype(int) @ pat["A"].astype(int)) > 0
        pCB = (pat["C"].astype(int) @ pat["B"].astype(int)) > 0
        H, G = _Triplets(), _Triplets()
        # vector sources: bounds of rows and variables, linear cost
        vsz = {"mb": N * nx, "lg": N * ng, "ug": N * ng, "lgN": ng, "ugN": ng, "x0": nx,
               "lbx": N * nx, "ubx": N * nx, "lbu": N * nu, "ubu": N * nu, "q": (N + 1) * nx,
               "r": N * nu, "rho1": (N + 1) * ng, "zero": 1, "inf": 1, "minf": 1}
        vo, acc = {}, 0
        for key, size in vsz.items():
            vo[key], acc = acc, acc + size
        self._vo, self._vsrc = vo, np.zeros(acc)
        self._vsrc[vo["inf"]], self._vsrc[vo["minf"]] = np.inf, -np.inf
        lbx_i, ubx_i, g_i = np.zeros(nv, int), np.zeros(nv, int), np.full(nv, vo["zero"])
        lba_i, uba_i = [], []
        row = 0
        for k in range(N + 1):
            H.block(xo[k], xo[k], pQ, o["Q"] + k * nx * nx, nx)
            xs = xo[k] + np.arange(nx)
            g_i[xs] = vo["q"] + k * nx + np.arange(nx)
            if k == 0:
                lbx_i[xs] = ubx_i[xs] = vo["x0"] + np.arange(nx)
            else:
                lbx_i[xs] = vo["lbx"] + (k - 1) * nx + np.arange(nx)
                ubx_i[xs] = vo["ubx"] + (k - 1) * nx + np.arange(nx)
            if k == N:
                break
            us = uo[k] + np.arange(nu)
            H.block(uo[k], uo[k], pat["R"], o["R"] + k * nu * nu, nu)
            H.block(uo[k], xo[k], pat["S"], o["S"] + k * nu * nx, nx)
            H.block(xo[k], uo[k], pat["S"].T, o["S"] + k * nu * nx, 1, nx)
            g_i[us] = vo["r"] + k * nu + np.arange(nu)
            lbx_i[us] = vo["lbu"] + k * nu + np.arange(nu)
            ubx_i[us] = vo["ubu"] + k * nu + np.arange(nu)
            # dynamics rows: A x + B u - x+ = -b
            G.block(row, xo[k], pat["A"], o["A"] + k * nx * nx, nx)
            G.block(row, uo[k], pat["B"], o["B"] + k * nx * nu, nu)
            G.entries(row + np.arange(nx), xo[k + 1] + np.arange(nx), np.full(nx, o["mone"]))
            lba_i.append(vo["mb"] + k * nx + np.arange(nx))
            uba_i.append(vo["mb"] + k * nx + np.arange(nx))
            row += nx
            stages = [(k, k)] + ([(N, N)] if k == N - 1 else [])
            for src_stage, slot in stages:
                term = src_stage == N
                for i in range(ng):
                    sides = (1, -1) if dims.soft[i] else (0,)
                    for side in sides:
                        if term:
                            G.block(row, xo[k], pCA[i:i + 1], o["CA"] + i * nx, nx)
                            G.block(row, uo[k], pCB[i:i + 1], o["CB"] + i * nu, nu)
                            lo, hi = vo["lgN"] + i, vo["ugN"] + i
                        else:
                            G.block(row, xo[k], pat["C"][i:i + 1], o["C"] + (k * ng + i) * nx, nx)
                            G.block(row, uo[k], pat["D"][i:i + 1], o["D"] + (k * ng + i) * nu, nu)
                            lo, hi = vo["lg"] + k * ng + i, vo["ug"] + k * ng + i
                        if side:
                            col = so[k] + pos[i] + (ns if term else 0)
                            G.entries(row, col, o["one"] if side > 0 else o["mone"])
                        lba_i.append([vo["minf"] if side < 0 else lo])
                        uba_i.append([vo["inf"] if side > 0 else hi])
                        row += 1
                if ns:
                    cols = so[k] + np.arange(ns) + (ns if term else 0)
                    H.entries(cols, cols, o["rho2"] + src_stage * ng + soft)
                    g_i[cols] = vo["rho1"] + src_stage * ng + soft
                    lbx_i[cols] = vo["zero"]
                    ubx_i[cols] = vo["inf"]
        self._Hsp, self._Hsrc = H.build(nv, nv)
        self._Asp, self._Asrc = G.build(row, nv)
        self._lbx_i, self._ubx_i, self._g_i = lbx_i, ubx_i, g_i
        self._lba_i, self._uba_i = np.concatenate(lba_i), np.concatenate(uba_i)
        self._xidx = (xo[:, None] + np.arange(nx)).ravel()
        self._uidx = (uo[:, None] + np.arange(nu)).ravel()
        ng_hp = [ng + ns] * N + [0]
        ng_hp[N - 1] += ng + ns
        opts = {"N": N, "nx": [nx] * (N + 1), "nu": [nu + s for s in nsig] + [0], "ng": ng_hp,
                "print_time": False, "error_on_fail": False, "verbose": False,
                "hpipm": {"mode": mode, "iter_max": self.max_iter, "res_g_max": self.tol,
                          "res_b_max": self.tol, "res_d_max": self.tol, "res_m_max": self.tol}}
        self._solver = ca.conic("hpipm_ocp", "hpipm", {"h": self._Hsp, "a": self._Asp}, opts)
        self.nv, self.nrow = nv, row

    def _fill(self, qp: OcpQp) -> None:
        o, m, N = self._mo, self._msrc, self.dims.N
        for key, arr in (("A", qp.A), ("B", qp.B), ("Q", qp.Q), ("S", qp.S), ("R", qp.R),
                         ("C", qp.C[:N]), ("D", qp.D), ("rho2", qp.rho2)):
            m[o[key]:o[key] + arr.size] = arr.ravel()
        CN = qp.C[N]
        m[o["CA"]:o["CA"] + CN.size] = (CN @ qp.A[N - 1]).ravel()
        m[o["CB"]:o["CB"] + qp.D[0].size] = (CN @ qp.B[N - 1]).ravel()
        shift = CN @ qp.b[N - 1]
        vo, v = self._vo, self._vsrc
        for key, arr in (("mb", -qp.b), ("lg", qp.lg[:N]), ("ug", qp.ug[:N]), ("lgN", qp.lg[N] - shift),
                         ("ugN", qp.ug[N] - shift), ("x0", qp.x0), ("lbx", qp.lbx[1:]),
                         ("ubx", qp.ubx[1:]), ("lbu", qp.lbu), ("ubu", qp.ubu), ("q", qp.q),
                         ("r", qp.r), ("rho1", qp.rho1)):
            v[vo[key]:vo[key] + arr.size] = arr.ravel()

    def solve(self, qp: OcpQp) -> QpSolution:
        """Solve ``qp``; see :class:`~platoonmpc.qp.base.QpSolver`."""
        t0 = time.perf_counter()
        dims = self.dims
        self._fill(qp)
        v = self._vsrc
        try:
            res = self._solver(
                h=ca.DM(self._Hsp, self._msrc[self._Hsrc]), a=ca.DM(self._Asp, self._msrc[self._Asrc]),
                g=v[self._g_i], lbx=v[self._lbx_i], ubx=v[self._ubx_i],
                lba=v[self._lba_i], uba=v[self._uba_i])
            z = np.asarray(res["x"]).ravel()
            stats = self._solver.stats()
            status = _HPIPM_STATUS.get(int(stats.get("return_status", 3)), QpStatus.FAILED)
            iters = int(stats.get("iter_count", -1))
        except RuntimeError as err:  # CasADi raises on internal failures
            z = np.full(self.nv, np.nan)
            status, iters, stats = QpStatus.FAILED, -1, {"error": str(err)}
        if not np.all(np.isfinite(z)):
            status = QpStatus.FAILED
        x = z[self._xidx].reshape(dims.N + 1, dims.nx)
        u = z[self._uidx].reshape(dims.N, dims.nu)
        slack = soft_violation(qp, x, u)
        return QpSolution(x, u, slack, status, iters, 1e3 * (time.perf_counter() - t0),
                          {"return_status": stats.get("return_status")})


def soft_violation(qp: OcpQp, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Violation ``max(lg − g, g − ug, 0)`` of the soft rows at a primal point, (N+1, ng)."""
    g = np.einsum("tij,tj->ti", qp.C, x)
    g[:-1] += np.einsum("tij,tj->ti", qp.D, u)
    with np.errstate(invalid="ignore"):
        viol = np.maximum(np.maximum(qp.lg - g, g - qp.ug), 0.0)
    viol[:, ~qp.dims.soft] = 0.0
    return np.nan_to_num(viol, nan=np.inf)
