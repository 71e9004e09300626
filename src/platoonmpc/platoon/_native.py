"""Native kernel of the follower's rear-end source choice (:func:`.guidance.front_bound`).

Node by node the lower of the radar track's bound ``s_t − β σ_t`` and the V2V
prediction's ``s_p − β σ_p`` (the track itself where it is the lower at every node, the
common case): five to seven NumPy calls on arrays of N + 1 entries, whose per-call cost
dominated. Here it is one
call of a small extension module (:func:`platoonmpc.codegen.compiled_extension`, compiled
at first use and cached; the arrays through the buffer protocol). The operations are
NumPy's, each rounded as there (floating-point contraction off: no fused multiply-adds), so
the choice is NumPy's (a NaN compares false there as here) and the values are copied. Without a compiler or Python's
headers, or for arrays it does not take, :func:`front_bound` returns None and the caller
keeps its NumPy path (tests/platoon/test_guidance.py compares both).
"""

from __future__ import annotations

import numpy as np

from ..codegen import compiled_extension

_SOURCE = r"""
#ifdef __clang__
#pragma clang fp contract(off)
#else
#pragma GCC optimize("fp-contract=off")
#endif
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

/* front_bound(beta, s_t, sig_t, s_p, sig_p, out): whether s_t - beta sig_t < s_p - beta
   sig_p at every node (float64 arrays (n,), C-contiguous); if not, out (2 x n) holds
   np.where of that test between (s_t, sig_t) and (s_p, sig_p) */
static PyObject *front_bound(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    if (n != 6) {
        PyErr_SetString(PyExc_TypeError, "front_bound takes 6 arguments");
        return NULL;
    }
    double beta = PyFloat_AsDouble(a[0]);
    if (PyErr_Occurred()) return NULL;
    Py_buffer b[5];
    int got = 0;
    for (; got < 5; ++got) {
        int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (got == 4 ? PyBUF_WRITABLE : 0);
        if (PyObject_GetBuffer(a[1 + got], &b[got], flags) < 0) break;
        if (b[got].itemsize != 8 || strcmp(b[got].format, "d") != 0
                || (got < 4 && b[got].ndim != 1)
                || b[got].len != (got == 4 ? 2 : 1) * b[0].len) {
            PyBuffer_Release(&b[got]);
            PyErr_SetString(PyExc_ValueError, "front_bound: float64 arrays (n,) of one n "
                            "and out (2, n)");
            break;
        }
    }
    PyObject *res = NULL;
    if (got == 5) {
        const double *st = b[0].buf, *gt = b[1].buf, *sp = b[2].buf, *gp = b[3].buf;
        double *out = b[4].buf;
        Py_ssize_t m = b[0].len / 8, lower = 0;
        while (lower < m && st[lower] - beta * gt[lower] < sp[lower] - beta * gp[lower])
            ++lower;
        if (lower < m)  /* not the track at every node: node by node */
            for (Py_ssize_t i = 0; i < m; ++i) {
                int track = st[i] - beta * gt[i] < sp[i] - beta * gp[i];
                out[i] = track ? st[i] : sp[i];
                out[m + i] = track ? gt[i] : gp[i];
            }
        res = lower == m ? Py_True : Py_False;
        Py_INCREF(res);
    }
    while (got-- > 0) PyBuffer_Release(&b[got]);
    return res;
}

static PyMethodDef methods[] = {
    {"front_bound", (PyCFunction)(void (*)(void))front_bound, METH_FASTCALL, NULL},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "pmpc_platoon_calls", NULL, -1,
                                    methods};

PyMODINIT_FUNC PyInit_pmpc_platoon_calls(void) { return PyModule_Create(&module); }
"""

_MODULE: list = []  # [module or None] once tried


def front_bound(beta: float, track, s_p, sig_p):
    """``track`` (the pair ``(s_t, sig_t)`` itself) where ``s_t − beta·sig_t < s_p −
    beta·sig_p`` at every node, else ``np.where`` of that test between the pairs (new
    arrays), for float64 arrays (n,) of one length, C-contiguous; None without the
    extension module or for other arrays."""
    if not _MODULE:
        _MODULE.append(compiled_extension("pmpc_platoon_calls", _SOURCE))
    mod = _MODULE[0]
    if mod is None:
        return None
    s_t, sig_t = track
    out = np.empty((2, len(s_t)))
    try:
        everywhere = mod.front_bound(beta, s_t, sig_t, s_p, sig_p, out)
    except (TypeError, ValueError, BufferError):
        return None
    return track if everywhere else (out[0], out[1])
