"""OCP-structured QP data: the one object every QP back-end consumes.

The QP is the stage-wise problem that a multiple-shooting SQP produces (paper eq. 11 in
its OCP form; variables are usually the *step* around the linearisation trajectory, in
scaled coordinates):

.. math::

    \\min \\sum_{t=0}^{N} \\tfrac12 x_t^\\top Q_t x_t + q_t^\\top x_t
        + \\sum_{t=0}^{N-1} \\tfrac12 u_t^\\top R_t u_t + u_t^\\top S_t x_t + r_t^\\top u_t
        + \\sum_{t,i\\,\\text{soft}} \\rho_{1} \\sigma_{t,i} + \\tfrac12 \\rho_{2} \\sigma_{t,i}^2

subject to ``x_0 = x0``, ``x_{t+1} = A_t x_t + B_t u_t + b_t``,
``lbx_t <= x_t <= ubx_t``, ``lbu_t <= u_t <= ubu_t`` and the general rows
``lg_t - σ_t <= C_t x_t + D_t u_t <= ug_t + σ_t`` (``D_N = 0``), where ``σ_t >= 0`` exists
only for the rows flagged soft (``σ = 0`` otherwise). The soft rows are an exact
(ℓ1) penalty: with ``ρ1`` above the optimal multiplier the slack is zero whenever the
hard problem is feasible, and every QP is feasible whatever the data.

Dimensions, the soft mask and the structural sparsity (which block entries can ever be
non-zero) are fixed in :class:`OcpDims` once; values live in pre-allocated arrays of
:class:`OcpQp` that the problem builder overwrites each step.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class OcpDims:
    """Structure of an OCP-QP: sizes, soft rows and structural sparsity of the blocks.

    Parameters
    ----------
    N, nx, nu, ng : int
        Horizon, states, inputs and general constraint rows per stage (constant).
    soft : ndarray of bool, shape (ng,)
        Rows of ``C x + D u`` that carry an exact-penalty slack.
    pattern : dict[str, ndarray of bool], optional
        Structural non-zeros of the blocks ``A (nx,nx)``, ``B (nx,nu)``, ``Q (nx,nx)``,
        ``S (nu,nx)``, ``R (nu,nu)``, ``C (ng,nx)``, ``D (ng,nu)``; missing keys = dense.
        Entries outside the pattern are ignored by sparse back-ends.
    """

    N: int
    nx: int
    nu: int
    ng: int
    soft: np.ndarray
    pattern: dict = field(default_factory=dict)

    def block_pattern(self, name: str) -> np.ndarray:
        """Boolean structural pattern of block ``name`` (dense when not given)."""
        shapes = {"A": (self.nx, self.nx), "B": (self.nx, self.nu), "Q": (self.nx, self.nx),
                  "S": (self.nu, self.nx), "R": (self.nu, self.nu), "C": (self.ng, self.nx),
                  "D": (self.ng, self.nu)}
        pat = self.pattern.get(name)
        if pat is None:
            return np.ones(shapes[name], dtype=bool)
        pat = np.asarray(pat, dtype=bool)
        if pat.shape != shapes[name]:
            raise ValueError(f"pattern[{name!r}] has shape {pat.shape}, expected {shapes[name]}")
        return pat


class OcpQp:
    """Values of one OCP-QP (arrays pre-allocated from :class:`OcpDims`).

    Attributes (shapes with N stages): ``A (N,nx,nx)``, ``B (N,nx,nu)``, ``b (N,nx)``,
    ``Q (N+1,nx,nx)``, ``q (N+1,nx)``, ``R (N,nu,nu)``, ``S (N,nu,nx)``, ``r (N,nu)``,
    ``lbx, ubx (N+1,nx)``, ``lbu, ubu (N,nu)``, ``C (N+1,ng,nx)``, ``D (N,ng,nu)``,
    ``lg, ug (N+1,ng)`` (±inf allowed), ``rho1, rho2 (N+1,ng)`` (penalties of soft rows,
    ignored for hard rows), ``x0 (nx,)`` fixed initial state (``lbx[0]/ubx[0]`` unused).
    """

    def __init__(self, dims: OcpDims):
        N, nx, nu, ng = dims.N, dims.nx, dims.nu, dims.ng
        self.dims = dims
        z = np.zeros
        self.A, self.B, self.b = z((N, nx, nx)), z((N, nx, nu)), z((N, nx))
        self.Q, self.q = z((N + 1, nx, nx)), z((N + 1, nx))
        self.R, self.S, self.r = z((N, nu, nu)), z((N, nu, nx)), z((N, nu))
        self.lbx, self.ubx = np.full((N + 1, nx), -np.inf), np.full((N + 1, nx), np.inf)
        self.lbu, self.ubu = np.full((N, nu), -np.inf), np.full((N, nu), np.inf)
        self.C, self.D = z((N + 1, ng, nx)), z((N, ng, nu))
        self.lg, self.ug = np.full((N + 1, ng), -np.inf), np.full((N + 1, ng), np.inf)
        self.rho1, self.rho2 = np.ones((N + 1, ng)), np.ones((N + 1, ng))
        self.x0 = z(nx)

    def copy(self) -> "OcpQp":
        """Deep copy (the arrays are duplicated)."""
        new = OcpQp(self.dims)
        for name, val in vars(self).items():
            if isinstance(val, np.ndarray):
                setattr(new, name, val.copy())
        return new

    def to_npz(self) -> dict[str, np.ndarray]:
        """Arrays for ``np.savez`` (recorded QPs for tests and benchmarks)."""
        d = {k: v for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        d["soft"] = self.dims.soft
        for key, pat in self.dims.pattern.items():
            d[f"pattern_{key}"] = np.asarray(pat)
        return d

    @classmethod
    def from_npz(cls, data) -> "OcpQp":
        """Inverse of :meth:`to_npz` (accepts an ``np.load`` result)."""
        A, C = data["A"], data["C"]
        pattern = {k[8:]: data[k] for k in data.keys() if k.startswith("pattern_")}
        dims = OcpDims(N=A.shape[0], nx=A.shape[1], nu=data["B"].shape[2], ng=C.shape[1],
                       soft=np.asarray(data["soft"], dtype=bool), pattern=pattern)
        qp = cls(dims)
        for key in vars(qp):
            if key in data and isinstance(getattr(qp, key), np.ndarray):
                setattr(qp, key, np.array(data[key], dtype=float))
        return qp


class QpStatus(enum.IntEnum):
    """Outcome of one QP solve, as seen by the controller."""

    SOLVED = 0
    INACCURATE = 1  # iteration limit or step-length limit: usable only with care
    FAILED = 2  # NaN, exception or unusable result


@dataclass
class QpSolution:
    """Primal solution of an :class:`OcpQp` plus solver status and timing.

    Attributes
    ----------
    x : ndarray (N+1, nx)
    u : ndarray (N, nu)
    slack : ndarray (N+1, ng)
        Size of the soft-row violation ``max(lg - g, g - ug, 0)`` (0 for hard rows).
    status : QpStatus
    iterations : int
    solve_ms : float
        Wall time of the back-end call including data transfer [ms].
    """

    x: np.ndarray
    u: np.ndarray
    slack: np.ndarray
    status: QpStatus
    iterations: int
    solve_ms: float
    info: dict = field(default_factory=dict)
