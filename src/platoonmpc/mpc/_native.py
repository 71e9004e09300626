"""Native kernels of the controller's per-step glue: the reach check, the stage parameters,
the plan's shift and the SQP step.

Around its two compiled calls (stage map, condensing) and the QP back-end a controller step
ran some forty NumPy calls on arrays of N + 1 rows, whose per-call cost (≈ 1 µs each in the
closed loop), not arithmetic, dominated. Here they are a few C calls, compiled at first
use (cached; where they cannot be built the callers keep their NumPy paths, which are the
reference the tests compare with bit for bit: tests/mpc/test_reach_native.py,
tests/mpc/test_glue_native.py):

* the reach check (:meth:`~platoonmpc.mpc.controller.MpccController._within_reach`): the
  scaled steps ``ω_D`` of the hardest braking, the rear-end rows' values
  ``A_rear[:, ::nu] ω_D`` and their comparison with the bounds; a ctypes library
  (:func:`load`, :class:`Reach`) bound once to the QP's arrays;
* :func:`glue`, an extension module (:func:`platoonmpc.codegen.compiled_extension`: it takes
  the arrays that are new at every step through the buffer protocol, ≈ 0.05 µs each where
  ctypes needs ≈ 1 µs) with ``fill`` (:meth:`~platoonmpc.mpc.problem.MpccProblem.fill`'s
  assignments), ``shift`` (the plan one stage on and the shift model's inputs,
  :meth:`~platoonmpc.mpc.horizon.RecedingHorizonController._shift`) and ``update`` (the SQP
  step unscaled and added to the plan). Arguments it does not take (other shapes or types,
  a list) raise, and the caller then runs its NumPy path.

**The same numbers.** Copies, and the arithmetic of the NumPy paths in the same order with
floating-point contraction off (no fused multiply-adds, which NumPy does not use either):
``np.maximum`` with its NaN rule, the product of the strided rows (not contiguous, so
NumPy's matmul sums them itself, from 0 in order of the columns, without BLAS), the step
``x̄ + x T`` rounded twice.
"""

from __future__ import annotations

import ctypes

import numpy as np

from ..codegen import compiled_c_once, compiled_extension
from . import stage as st
from .model import NU, NX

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

_GLUE = r"""
#ifdef __clang__
#pragma clang fp contract(off)
#else
#pragma GCC optimize("fp-contract=off")
#endif
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

/* the memory of a float64 array of shape (n0,) (n1 < 0) or (n0, n1), any strides
   (n0 < 0: any first extent) */
static int view(PyObject *o, Py_buffer *b, Py_ssize_t n0, Py_ssize_t n1, int writable) {
    if (PyObject_GetBuffer(o, b, PyBUF_STRIDES | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0)
        return -1;
    int nd = n1 < 0 ? 1 : 2;
    if (b->ndim != nd || b->itemsize != 8 || b->format == NULL || strcmp(b->format, "d") != 0
            || (n0 >= 0 && b->shape[0] != n0) || (nd == 2 && b->shape[1] != n1)) {
        PyBuffer_Release(b);
        PyErr_SetString(PyExc_ValueError, "a float64 array of another shape");
        return -1;
    }
    return 0;
}

#define AT1(v, i) (*(double *)((char *)(v).buf + (i) * (v).strides[0]))
#define AT2(v, i, j) (*(double *)((char *)(v).buf + (i) * (v).strides[0] + (j) * (v).strides[1]))

/* fill(P_rows, xbar, ubar, u_prev, frame_cols, s_ref, margin, s_max): MpccProblem.fill's
   assignments, P_rows (N+1, NP) row-major */
static PyObject *fill(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    Py_buffer v[8];
    int got = 0;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "fill takes 8 arrays");
        return NULL;
    }
    if (view(args[0], &v[0], -1, 58, 1) < 0) return NULL;
    got = 1;
    Py_ssize_t n = v[0].shape[0], N = n - 1;
    const Py_ssize_t n0[8] = {0, n, N, 3, n, n, n, n}, n1[8] = {0, 7, 3, -1, 9, -1, -1, -1};
    for (; got < 8; ++got)
        if (view(args[got], &v[got], n0[got], n1[got], 0) < 0) break;
    if (got == 8 && v[0].strides[1] == 8) {
        for (Py_ssize_t t = 0; t <= N; ++t) {
            double *row = &AT2(v[0], t, 0);
            for (int j = 0; j < 7; ++j) row[j] = AT2(v[1], t, j);
            for (int j = 0; j < 3; ++j) row[7 + j] = t == 0 ? AT1(v[3], j) : AT2(v[2], t - 1, j);
            for (int j = 0; j < 9; ++j) row[20 + j] = AT2(v[4], t, j);
            row[29] = AT1(v[5], t);
            row[30] = AT1(v[6], t);
            row[31] = AT1(v[7], t);
        }
        for (Py_ssize_t t = 0; t < N; ++t) {  /* after all u_{t-1}: as NumPy, u_t - u_{t-1} */
            double *row = &AT2(v[0], t, 0), *next = &AT2(v[0], t + 1, 0);
            for (int j = 0; j < 3; ++j) row[10 + j] = next[7 + j] - row[7 + j];
            for (int j = 0; j < 7; ++j) row[13 + j] = AT2(v[1], t + 1, j);
        }
    } else if (got == 8) {
        PyErr_SetString(PyExc_ValueError, "P_rows must have contiguous rows");
    }
    for (int i = 0; i < got; ++i) PyBuffer_Release(&v[i]);
    if (PyErr_Occurred()) return NULL;
    Py_RETURN_NONE;
}

/* shift(xbar, ubar, in_x, in_u[, in_up]): the plan one stage on (the last rows kept),
   then the model's inputs: the new last-but-one state, the last input (and the one
   before it) */
static PyObject *shift(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    Py_buffer v[5];
    int got = 0;
    if (nargs != 4 && nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "shift takes 4 or 5 arrays");
        return NULL;
    }
    if (view(args[1], &v[1], -1, 3, 1) < 0) return NULL;
    Py_ssize_t N = v[1].shape[0];
    if (N < 2) {
        PyBuffer_Release(&v[1]);
        PyErr_SetString(PyExc_ValueError, "a plan of 2 stages or more");
        return NULL;
    }
    if (view(args[0], &v[0], N + 1, 7, 1) < 0) {
        PyBuffer_Release(&v[1]);
        return NULL;
    }
    const Py_ssize_t n0[5] = {0, 0, 7, 3, 3};
    for (got = 2; got < nargs; ++got)
        if (view(args[got], &v[got], n0[got], -1, 1) < 0) break;
    if (got == nargs) {
        for (Py_ssize_t t = 0; t < N; ++t)
            for (int j = 0; j < 7; ++j) AT2(v[0], t, j) = AT2(v[0], t + 1, j);
        for (Py_ssize_t t = 0; t + 1 < N; ++t)
            for (int j = 0; j < 3; ++j) AT2(v[1], t, j) = AT2(v[1], t + 1, j);
        for (int j = 0; j < 7; ++j) AT1(v[2], j) = AT2(v[0], N - 1, j);
        for (int j = 0; j < 3; ++j) AT1(v[3], j) = AT2(v[1], N - 1, j);
        if (nargs == 5)
            for (int j = 0; j < 3; ++j) AT1(v[4], j) = AT2(v[1], N - 2, j);
    }
    for (int i = 0; i < got; ++i) PyBuffer_Release(&v[i]);
    if (PyErr_Occurred()) return NULL;
    Py_RETURN_NONE;
}

/* update(xbar, ubar, x, T, xbar_out, ubar_out): the SQP step in physical units,
   d = x * T (x (N+1, nx + nu) scaled, T its scaling), xbar_out = xbar + d[:, :nx],
   ubar_out = ubar + d[1:, nx:] (NumPy's two roundings: no fused multiply-add) */
static PyObject *update(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    Py_buffer v[6];
    int got = 0;
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "update takes 6 arrays");
        return NULL;
    }
    if (view(args[1], &v[1], -1, 3, 0) < 0) return NULL;
    got = 1;
    Py_ssize_t N = v[1].shape[0];
    const Py_ssize_t n0[6] = {N + 1, N, N + 1, 10, N + 1, N}, n1[6] = {7, 3, 10, -1, 7, 3};
    for (int i = 0; i < 6 && got < 6; ++i) {
        if (i == 1) continue;
        if (view(args[i], &v[i], n0[i], n1[i], i >= 4) < 0) break;
        ++got;
    }
    if (got == 6) {
        for (Py_ssize_t t = 0; t <= N; ++t) {
            for (int j = 0; j < 7; ++j)
                AT2(v[4], t, j) = AT2(v[0], t, j) + AT2(v[2], t, j) * AT1(v[3], j);
            if (t > 0)
                for (int j = 0; j < 3; ++j)
                    AT2(v[5], t - 1, j) = AT2(v[1], t - 1, j) + AT2(v[2], t, 7 + j) * AT1(v[3], 7 + j);
        }
        for (int i = 0; i < 6; ++i) PyBuffer_Release(&v[i]);
        Py_RETURN_NONE;
    }
    PyBuffer_Release(&v[1]);
    for (int i = 0, k = 1; i < 6 && k < got; ++i)
        if (i != 1) { PyBuffer_Release(&v[i]); ++k; }
    return NULL;
}

static PyMethodDef methods[] = {
    {"update", (PyCFunction)(void (*)(void))update, METH_FASTCALL, "the SQP step"},
    {"fill", (PyCFunction)(void (*)(void))fill, METH_FASTCALL, "MpccProblem.fill's assignments"},
    {"shift", (PyCFunction)(void (*)(void))shift, METH_FASTCALL, "the plan's shift"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "pmpc_glue", NULL, -1, methods};

PyMODINIT_FUNC PyInit_pmpc_glue(void) { return PyModule_Create(&module); }
"""

# the state and input sizes and the stage-parameter layout the glue kernels know
assert (NX, NU, st.P_XI, st.P_W, st.P_XN, st.P_FRAME, st.P_SREF, st.P_MARGIN, st.P_SMAX,
        st.NP) == (7, 3, slice(0, 10), slice(10, 13), slice(13, 20), slice(20, 29), 29, 30,
                   31, 58)

_GLUE_MODULE: list = []  # [module or None] once tried


def glue():
    """The controller's glue kernels (a compiled extension module: ``fill``, ``shift``,
    ``update``), or None where code generation or Python's headers are unavailable."""
    if not _GLUE_MODULE:
        _GLUE_MODULE.append(compiled_extension("pmpc_glue", _GLUE))
    return _GLUE_MODULE[0]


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
