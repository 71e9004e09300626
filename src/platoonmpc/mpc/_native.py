"""Native kernel of the controller's reach check: the rear-end rows at the hardest braking.

Before each condensed QP, :meth:`~platoonmpc.mpc.controller.MpccController._within_reach`
evaluates the rear-end rows at the hardest braking from the plan (module notes of
:mod:`~platoonmpc.mpc.controller`): the scaled steps ``ω_D`` of D ramped down at the rate
bound, the rows' values ``A_rear[:, ::nu] ω_D`` and their comparison with the bounds. In
NumPy that is nine calls on arrays of N + 1 entries, whose per-call cost (≈ 1 µs each in
the closed loop), not arithmetic, dominated; here it is one C call, compiled at first use
by :func:`platoonmpc.codegen.compiled_c_once` (cached; no compiler: :func:`load` returns
None and the controller keeps its NumPy path, which is the reference).

**The same numbers.** The operations of the NumPy path in the same order, with
floating-point contraction off (no fused multiply-adds, which NumPy does not use either):
``np.maximum`` with its NaN rule, and the product of the strided rows (not contiguous, so
NumPy's matmul sums them itself, from 0 in order of the columns, without BLAS). The tests
compare both paths bit for bit (tests/mpc/test_reach_native.py).
"""

from __future__ import annotations

import ctypes

import numpy as np

from ..codegen import compiled_c_once

SOURCE = r"""
#ifdef __clang__
#pragma clang fp contract(off)
#else
#pragma GCC optimize("fp-contract=off")
#endif
#include <math.h>
#include <stdint.h>

typedef struct {
    int64_t N, nu;           /* stages with an input, inputs per stage */
    const double *ramp;      /* N: D's fall at the rate bound after 1..N stages */
    double d_min, t_du;      /* D_min, the scaling of D's step */
    const double *dw;        /* the plan's steps of D, stride dw_stride */
    int64_t dw_stride;
    const double *A;         /* N + 1 rear-end rows of A, stride a_stride (row length N nu) */
    int64_t a_stride;
    const double *ub;        /* their upper bounds, stride ub_stride */
    int64_t ub_stride;
    double *D, *wD, *reach;  /* out: N + 1, N, N + 1 */
} reach_t;

/* the braking's D and scaled steps wD from the applied D, the rows' values at wD; 1 if a
   value exceeds its bound, else 0 */
int64_t pmpc_reach(const reach_t *q, double d_applied) {
    int64_t N = q->N, nu = q->nu, hit = 0;
    double *D = q->D, *wD = q->wD;
    for (int64_t t = 0; t < N; ++t) {
        double d = d_applied - q->ramp[t];
        D[t + 1] = (d >= q->d_min || isnan(d)) ? d : q->d_min;  /* np.maximum */
    }
    D[0] = d_applied;
    for (int64_t t = 0; t < N; ++t)
        wD[t] = ((D[t + 1] - D[t]) - q->dw[t * q->dw_stride]) / q->t_du;
    for (int64_t i = 0; i <= N; ++i) {
        const double *a = q->A + i * q->a_stride;
        double s = 0.0;
        for (int64_t j = 0; j < N; ++j) s += a[j * nu] * wD[j];
        q->reach[i] = s;
        if (s > q->ub[i * q->ub_stride]) hit = 1;
    }
    return hit;
}
"""

_P = ctypes.c_void_p


class _Reach(ctypes.Structure):
    _fields_ = [("N", ctypes.c_int64), ("nu", ctypes.c_int64), ("ramp", _P),
                ("d_min", ctypes.c_double), ("t_du", ctypes.c_double), ("dw", _P),
                ("dw_stride", ctypes.c_int64), ("A", _P), ("a_stride", ctypes.c_int64),
                ("ub", _P), ("ub_stride", ctypes.c_int64), ("D", _P), ("wD", _P),
                ("reach", _P)]


def _declare(lib) -> None:
    lib.pmpc_reach.argtypes = [_P, ctypes.c_double]
    lib.pmpc_reach.restype = ctypes.c_int64


def load():
    """The compiled kernel (ctypes library), or None where code generation is unavailable."""
    return compiled_c_once("pmpc_reach", SOURCE, _declare)


def _strided(a: np.ndarray, n: int) -> tuple[int, int]:
    """Address and stride (in doubles) of a 1-D float view ``a`` of ``n`` entries."""
    if a.dtype != np.float64 or a.ndim != 1 or a.size != n or a.strides[0] % 8:
        raise ValueError(f"a 1-D float64 view of {n} entries expected, got {a.shape} {a.dtype}")
    return a.ctypes.data, a.strides[0] // 8


class Reach:
    """The kernel's arguments for one controller, in persistent buffers.

    Parameters
    ----------
    lib : ctypes library from :func:`load`
    ramp : ndarray (N,)
        D's fall at the rate bound after 1 … N stages.
    d_min, t_du : float
        D_min and the scaling of D's step.
    dw : ndarray (N,) view
        The plan's steps of D (the stage parameters' column, refilled in place).

    Attributes
    ----------
    D, wD, reach : ndarray (N+1,), (N,), (N+1,)
        The last call's braking D (applied first), scaled steps ω_D and row values.
    """

    def __init__(self, lib, ramp: np.ndarray, d_min: float, t_du: float, dw: np.ndarray):
        N = ramp.size
        self.lib, self.N = lib, N
        self._ramp = np.ascontiguousarray(ramp, dtype=float)
        self.D, self.wD, self.reach = np.zeros(N + 1), np.zeros(N), np.zeros(N + 1)
        q = self._q = _Reach()
        q.N, q.nu, q.ramp, q.d_min, q.t_du = N, 0, self._ramp.ctypes.data, d_min, t_du
        q.dw, q.dw_stride = _strided(dw, N)
        q.D, q.wD, q.reach = self.D.ctypes.data, self.wD.ctypes.data, self.reach.ctypes.data
        self._keep = [dw]  # the struct points into these
        self._ref = ctypes.byref(q)
        self.rows = None  # the (A, ub) bound last

    def bind(self, A: np.ndarray, ub: np.ndarray, nu: int) -> None:
        """The rear-end rows ``A`` (N+1, N nu; contiguous rows, a view) and their upper
        bounds ``ub`` (N+1,; a view) of the QP whose arrays are refilled in place."""
        N, q = self.N, self._q
        if A.shape != (N + 1, N * nu) or A.dtype != np.float64 or A.strides[1] != 8 \
                or A.strides[0] % 8:
            raise ValueError(f"rows ({N + 1}, {N * nu}) of contiguous float64 expected")
        q.A, q.a_stride, q.nu = A.ctypes.data, A.strides[0] // 8, nu
        q.ub, q.ub_stride = _strided(ub, N + 1)
        self._keep[1:] = [A, ub]
        self.rows = (A, ub)

    def __call__(self, d_applied: float) -> bool:
        """:attr:`D`, :attr:`wD` and :attr:`reach` from the applied D; whether a row's
        value exceeds its bound."""
        return self.lib.pmpc_reach(self._ref, d_applied) != 0
