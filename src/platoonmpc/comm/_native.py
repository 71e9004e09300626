"""Native kernel of the receiver's physics check (:mod:`platoonmpc.comm.plausibility`).

:meth:`~platoonmpc.comm.plausibility.PlausibilityChecker.check_physics` takes the largest
speed and acceleration along a received plan: eight NumPy calls on arrays of N entries,
whose per-call cost dominated. Here it is one C call, compiled at first use (cached): from
a small extension module (:func:`platoonmpc.codegen.compiled_extension`, the same kernel
source with a call taking the plan through the buffer protocol, ≈ 0.05 µs where ctypes'
argument conversion and the plan's copy into a buffer of known address cost ≈ 1.5 µs);
without Python's headers through ctypes (:func:`platoonmpc.codegen.compiled_c`); no
compiler: :func:`plan_extremes` returns None and the checker keeps its NumPy path. The
module's :func:`all_finite` is the wire's finiteness test of a plan (sender and receiver). The operations are NumPy's, in its order,
with libm's ``hypot`` (NumPy's) and floating-point contraction off, so the numbers are
NumPy's bit for bit (tests/comm).
"""

from __future__ import annotations

import ctypes
import threading

import numpy as np


_SOURCE = r"""
#ifdef __clang__
#pragma clang fp contract(off)
#else
#pragma GCC optimize("fp-contract=off")
#endif
#include <math.h>
#include <stdint.h>

/* out[0] = max_i |xy[i+1] - xy[i]| / dt, out[1] = max_i |v[i+1] - v[i]| / dt (v the
   node velocities), as np.hypot(...).max(): NaN if any is NaN, -inf if none */
void pmpc_plan_extremes(const double *xy, int64_t n, double dt, double *out) {
    double top_v = -INFINITY, top_a = -INFINITY, pvx = 0.0, pvy = 0.0;
    int nan_v = 0, nan_a = 0;
    for (int64_t i = 0; i + 1 < n; ++i) {
        double vx = (xy[2 * i + 2] - xy[2 * i]) / dt, vy = (xy[2 * i + 3] - xy[2 * i + 1]) / dt;
        double h = hypot(vx, vy);
        if (isnan(h)) nan_v = 1;
        else if (h > top_v) top_v = h;
        if (i > 0) {
            double g = hypot(vx - pvx, vy - pvy) / dt;
            if (isnan(g)) nan_a = 1;
            else if (g > top_a) top_a = g;
        }
        pvx = vx;
        pvy = vy;
    }
    out[0] = nan_v ? NAN : top_v;
    out[1] = nan_a ? NAN : top_a;
}
"""

_GLUE_HEAD = r"""
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>
"""

_GLUE = r"""
/* plan_extremes(xy, dt): pmpc_plan_extremes of a C-contiguous float64 plan (n x 2, n >= 2)
   as a tuple of two floats */
static PyObject *plan_extremes(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    if (n != 2) {
        PyErr_SetString(PyExc_TypeError, "plan_extremes takes 2 arguments");
        return NULL;
    }
    double dt = PyFloat_AsDouble(a[1]), out[2];
    if (PyErr_Occurred()) return NULL;
    Py_buffer b;
    if (PyObject_GetBuffer(a[0], &b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return NULL;
    if (b.itemsize != 8 || strcmp(b.format, "d") != 0 || b.len % 16 != 0 || b.len < 32) {
        PyBuffer_Release(&b);
        PyErr_SetString(PyExc_ValueError, "plan_extremes: float64 plan (n, 2), n >= 2");
        return NULL;
    }
    pmpc_plan_extremes((const double *)b.buf, b.len / 16, dt, out);
    PyBuffer_Release(&b);
    return Py_BuildValue("dd", out[0], out[1]);
}

/* all_finite(a): whether every entry of a float64 array (any strides, up to 8 axes) is
   finite (isfinite: no arithmetic, no floating-point flags) */
static PyObject *all_finite(PyObject *self, PyObject *obj) {
    Py_buffer b;
    if (PyObject_GetBuffer(obj, &b, PyBUF_RECORDS_RO) < 0) return NULL;
    if (b.itemsize != 8 || strcmp(b.format, "d") != 0 || b.ndim > 8) {
        PyBuffer_Release(&b);
        PyErr_SetString(PyExc_ValueError, "all_finite: a float64 array of up to 8 axes");
        return NULL;
    }
    Py_ssize_t total = 1, idx[8] = {0};
    for (int k = 0; k < b.ndim; ++k) total *= b.shape[k];
    int ok = 1;
    for (Py_ssize_t i = 0; i < total && ok; ++i) {
        const char *p = (const char *)b.buf;
        for (int k = 0; k < b.ndim; ++k) p += idx[k] * b.strides[k];
        ok = isfinite(*(const double *)p);
        for (int k = b.ndim - 1; k >= 0; --k) {  /* the next index, C order */
            if (++idx[k] < b.shape[k]) break;
            idx[k] = 0;
        }
    }
    PyBuffer_Release(&b);
    return PyBool_FromLong(ok);
}

static PyMethodDef methods[] = {
    {"plan_extremes", (PyCFunction)(void (*)(void))plan_extremes, METH_FASTCALL, NULL},
    {"all_finite", (PyCFunction)all_finite, METH_O, NULL},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "pmpc_plan_calls", NULL, -1,
                                    methods};

PyMODINIT_FUNC PyInit_pmpc_plan_calls(void) { return PyModule_Create(&module); }
"""

_CALLS: list = []  # [the extension module or None] once tried


def _calls():
    if not _CALLS:
        from ..codegen import compiled_extension  # (on first use: the wire imports light)
        _CALLS.append(compiled_extension("pmpc_plan_calls", _GLUE_HEAD + _SOURCE + _GLUE))
    return _CALLS[0]


def all_finite(a: np.ndarray) -> bool:
    """``bool(np.isfinite(a).all())`` of a float array: one native pass over a float64
    array in place (any strides; ≈ 0.2 µs where NumPy's two calls take ≈ 2–3 µs), else
    NumPy's."""
    mod = _CALLS[0] if _CALLS else _calls()
    if mod is not None:
        try:
            return mod.all_finite(a)
        except (TypeError, ValueError, BufferError):  # not float64 (or > 8 axes)
            pass
    return bool(np.isfinite(a).all())
_LIB: list = []  # [library or None] once tried: the hot path's check without a lock
_OUT = threading.local()


def _declare(lib) -> None:
    lib.pmpc_plan_extremes.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_double,
                                       ctypes.c_void_p]
    lib.pmpc_plan_extremes.restype = None


def _load():
    if not _LIB:
        from ..codegen import compiled_c_once
        _LIB.append(compiled_c_once("pmpc_plan_extremes", _SOURCE, _declare))
    return _LIB[0]


def plan_extremes(xy: np.ndarray, dt: float) -> tuple[float, float] | None:
    """Largest node-to-node speed and acceleration [m/s, m/s²] of the plan ``xy`` (n, 2)
    (C-contiguous float64, n ≥ 2; the acceleration is -inf for n = 2) at node spacing
    ``dt`` [s]; None without a compiler."""
    mod = _CALLS[0] if _CALLS else _calls()
    if mod is not None:
        try:
            return mod.plan_extremes(xy, dt)
        except (TypeError, ValueError, BufferError):  # other arrays: the copy below
            pass
    lib = _LIB[0] if _LIB else _load()
    if lib is None:
        return None
    n = xy.shape[0]
    try:
        out, ptr, plans = _OUT.buf
    except AttributeError:
        out = np.zeros(2)
        ptr, plans = out.ctypes.data, {}
        _OUT.buf = out, ptr, plans
    got = plans.get(n)
    if got is None:  # the plan copied into a buffer of known address: ``xy.ctypes`` per
        buf = np.zeros((n, 2))  # call costs ~1 µs, the copy ~0.1 µs
        got = plans[n] = buf, buf.ctypes.data
    got[0][...] = xy
    lib.pmpc_plan_extremes(got[1], n, dt, ptr)
    return float(out[0]), float(out[1])
