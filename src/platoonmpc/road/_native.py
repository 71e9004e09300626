"""Native kernels of the road's per-step calls: the frame table, the warm projections of a
plan and of one point, the re-sampling of a received plan.

A controller step evaluates the path frame along its plan and projects the car onto its
reference; a receiver projects every neighbour's plan onto its reference
(:meth:`~platoonmpc.road.centerline.Centerline.project_near`) and re-samples it on its own
horizon (:func:`~platoonmpc.platoon.neighbour.reconstruct`): a few dozen NumPy calls on
arrays of N + 1 entries, or a Python loop of float operations, whose per-call cost, not
arithmetic, dominated. Here each is one C call, compiled at first use by
:func:`platoonmpc.codegen.compiled_c` (cached; no compiler: :func:`load` returns None and
the callers keep their own paths). Measured hot (N + 1 = 21): a reconstruction 50 → 18 µs,
the frame 16.5 → 8.7 µs, ``project_near`` 29 → 6 µs, ``project_point`` 4.5 → 1.7 µs.

**The same numbers.** The C source of the road kernels holds two parts:

1. the frame of ``n`` points exactly as :func:`~platoonmpc.road.centerline._frame_function`
   has it compiled (the CasADi code of the same function, compiled with the same flags),
   called through a pointer so that it is never inlined into part 2;
2. the operations of the NumPy (or Python float) paths — reduction of s, knot interval,
   local coordinate, Newton iterations, ``np.interp`` (in a library of its own) — in the
   same order, with floating-point contraction off (``fp-contract=off``: no fused
   multiply-adds, which NumPy's and Python's arithmetic do not use either), and ``min`` /
   ``max`` / ``np.clip`` with their own tie rules (a signed zero is kept or not as they
   keep it), so every result is rounded as there.

Anything the other path would treat specially (a NaN, a point that does not converge, a
division by zero) makes a kernel return nonzero, and the caller then runs its own path,
which decides. The tests compare both paths bit for bit (tests/road/test_road_native.py).

**Calls.** The one-point kernels (``project_point``, ``heading_point``: three and two calls
per car and step in a platoon, by the car, its controller and the world; the car's and the
controller's pair as one ``project_point_heading`` call on an open path), the frame table,
``project_near`` and the re-sampling are called from a small extension module
(:func:`_calls`, built with :func:`~platoonmpc.codegen.compiled_extension`) through the
kernels' addresses: the same machine code, without ctypes' argument conversion, and the
arrays (C-contiguous float64) read and written in place through the buffer protocol
instead of being copied through work buffers (measured hot: ``project_point``
2.4 → 1.1 µs, ``heading_point`` 1.5 → 0.65 µs; a reconstruction 14.3 → 9.1 µs with
``project_near(frame=False)`` for a plan without covariances). Arrays the module does not
take, and every call without Python's headers, go through ctypes and the work buffers.
"""

from __future__ import annotations

import ctypes
import os
import threading

import casadi as ca
import numpy as np

from ..codegen import casadi_source, compiled_c_once, compiled_extension

_KERNELS = r"""
#ifdef __clang__
#pragma clang fp contract(off)
#else
#pragma GCC optimize("fp-contract=off")
#endif
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef int (*frame_fn)(const double **, double **, long long *, double *, int);
static frame_fn volatile FRAME = FRAME_SYMBOL;  /* through a pointer: never inlined here */

typedef struct {
    int64_t n, m, closed;   /* points, knot intervals, closed path */
    double length, inv_length, h, inv_h, m1, turn, wl, wr;
    const double *rows;     /* (m, 36): one row of spline coefficients per interval */
    double *coeffs;         /* (n, 36) work */
    double *extra;          /* (n, 5) work: u, s, heading offset, w_L, w_R */
    double *s, *s_new, *step, *kappa;  /* (n) work */
} road_t;

/* frame table (n, 13) at s: Centerline._frame_compiled's operations; 1 on a NaN */
int64_t pmpc_frame_table(road_t *r, const double *s, double *out) {
    int64_t n = r->n;
    for (int64_t i = 0; i < n; ++i) {
        double si = s[i], red, e1, e2;
        if (isnan(si)) return 1;
        if (r->closed) {
            double lap = floor(si * r->inv_length);
            red = si - lap * r->length;
            e1 = red + lap * r->length;
            e2 = lap * r->turn;
        } else {
            red = si > 0.0 ? si : 0.0;  /* np.maximum, np.minimum: the second on a tie */
            red = red < r->length ? red : r->length;
            e1 = red;
            e2 = 0.0;
        }
        double v = red * r->inv_h;
        v = r->m1 < v ? r->m1 : v;
        int64_t j = (int64_t)v;
        memcpy(r->coeffs + 36 * i, r->rows + 36 * j, 36 * sizeof(double));
        double *e = r->extra + 5 * i;
        e[0] = red - (double)j * r->h;
        e[1] = e1;
        e[2] = e2;
        e[3] = r->wl;
        e[4] = r->wr;
    }
    const double *arg[16] = {r->coeffs, r->extra};
    double *res[16] = {out};
    long long iw[16];
    double w[16];
    return FRAME(arg, res, iw, w, 0) ? 1 : 0;
}

/* Centerline.project_near's Newton iterations from s_guess; 0 = every point converged
   (s_out, e_c, e_l and the last frame table written), 1 = not (or a NaN) */
int64_t pmpc_project_near(road_t *r, const double *pts, const double *s_guess,
                          int64_t max_iter, double tol, double max_step,
                          double *s_out, double *e_c, double *e_l, double *tab) {
    int64_t n = r->n;
    double *s = r->s, *s_new = r->s_new, *step = r->step, *kappa = r->kappa;
    memcpy(s, s_guess, n * sizeof(double));
    if (max_iter < 1) return 1;
    for (int64_t it = 0; it < max_iter; ++it) {
        if (pmpc_frame_table(r, s, tab)) return 1;
        double big = 0.0;
        for (int64_t i = 0; i < n; ++i) {
            const double *f = tab + 13 * i;
            double dx = pts[2 * i] - f[1], dy = pts[2 * i + 1] - f[2], kap = f[4];
            double el = f[9] * dx + f[10] * dy;
            double ec = f[11] * dx + f[12] * dy;
            double den = 1.0 - kap * ec;
            den = den < 0.2 ? 0.2 : den;
            double st = el / den;
            if (isnan(st)) return 1;
            e_l[i] = el;
            e_c[i] = ec;
            kappa[i] = kap;
            step[i] = st;
            double a = fabs(st);
            big = a > big ? a : big;
        }
        if (big > max_step)  /* np.clip: a value at a bound stays itself (a signed zero) */
            for (int64_t i = 0; i < n; ++i) {
                double st = step[i] < -max_step ? -max_step : step[i];
                step[i] = st > max_step ? max_step : st;
            }
        double lo = INFINITY, hi = -INFINITY;
        for (int64_t i = 0; i < n; ++i) {
            s_new[i] = s[i] + step[i];
            lo = s_new[i] < lo ? s_new[i] : lo;
            hi = s_new[i] > hi ? s_new[i] : hi;
        }
        if (!r->closed && (lo < 0.0 || hi > r->length))
            for (int64_t i = 0; i < n; ++i) {
                double v = s_new[i] < 0.0 ? 0.0 : s_new[i];
                s_new[i] = v > r->length ? r->length : v;
            }
        if (big < tol || it == max_iter - 1) break;
        memcpy(s, s_new, n * sizeof(double));
    }
    for (int64_t i = 0; i < n; ++i) {
        double moved = s_new[i] - s[i];
        if (!(fabs(moved) < tol)) return 1;
        double ec = e_c[i], el = e_l[i], kap = kappa[i];
        e_c[i] = ec - kap * el * moved;
        e_l[i] = el + (kap * ec - 1.0) * moved;
        s_out[i] = s_new[i];
    }
    return 0;
}


/* Centerline._newton_point from s (Python's float operations; min/max as Python's);
   out = s, e_c, e_l, ok; returns 1 where Python would raise (a NaN index, a division by
   zero), else 0 */
int64_t pmpc_project_point(const road_t *r, double x, double y, double s, int64_t max_iter,
                           double tol, double max_step, double *out) {
    double px = 0, py = 0, d1x = 0, d1y = 0, d2x = 0, d2y = 0, dx = 0, dy = 0, g = 0;
    double sp2 = 0, moved = 0;
    int ok = 0;
    if (max_iter < 1) return 1;
    for (int64_t it = 0; it < max_iter; ++it) {
        double red;
        if (r->closed) {
            double v = s * r->inv_length;
            if (isnan(v) || isinf(v)) return 1;
            red = s - floor(v) * r->length;
        } else {
            red = 0.0 > s ? 0.0 : s;
            red = r->length < red ? r->length : red;
        }
        double v = red * r->inv_h;
        if (isnan(v)) return 1;
        int64_t i = (int64_t)v;
        i = r->m - 1 < i ? r->m - 1 : i;
        double u = red - (double)i * r->h;
        const double *k = r->rows + 36 * i;
        px = ((k[0] * u + k[9]) * u + k[18]) * u + k[27];
        py = ((k[1] * u + k[10]) * u + k[19]) * u + k[28];
        d1x = ((k[3] * u + k[12]) * u + k[21]) * u + k[30];
        d1y = ((k[4] * u + k[13]) * u + k[22]) * u + k[31];
        d2x = ((k[6] * u + k[15]) * u + k[24]) * u + k[33];
        d2y = ((k[7] * u + k[16]) * u + k[25]) * u + k[34];
        dx = x - px;
        dy = y - py;
        g = d1x * dx + d1y * dy;
        sp2 = d1x * d1x + d1y * d1y;
        double h1 = sp2 - d2x * dx - d2y * dy, h2 = 0.2 * sp2;
        double hess = h2 > h1 ? h2 : h1;
        if (hess == 0.0) return 1;
        double st = g / hess;
        st = -max_step > st ? -max_step : st;
        st = max_step < st ? max_step : st;
        s = red + st;
        if (!r->closed) {
            s = 0.0 > s ? 0.0 : s;
            s = r->length < s ? r->length : s;
        }
        moved = s - red;
        ok = fabs(moved) < tol;
        if (ok) break;
    }
    double sp = sqrt(sp2);
    if (sp == 0.0 || sp2 * sp == 0.0) return 1;
    double e_c = (d1x * dy - d1y * dx) / sp, e_l = g / sp;
    double kappa = (d1x * d2y - d1y * d2x) / (sp2 * sp);
    out[0] = s;
    out[1] = e_c - kappa * e_l * moved;
    out[2] = e_l + (kappa * e_c - 1.0) * moved;
    out[3] = ok;
    return 0;
}

/* Centerline.heading_point at s (Python's float operations); 1 where Python would raise
   (a NaN or infinite index), else 0 */
int64_t pmpc_heading_point(const road_t *r, double s, double *out) {
    double red, lap = 0.0;
    if (r->closed) {
        double v = s * r->inv_length;
        if (isnan(v) || isinf(v)) return 1;
        lap = floor(v);
        red = s - lap * r->length;
    } else {
        red = 0.0 > s ? 0.0 : s;
        red = r->length < red ? r->length : red;
    }
    double v = red * r->inv_h;
    if (isnan(v) || isinf(v)) return 1;
    int64_t i = (int64_t)v;
    i = r->m - 1 < i ? r->m - 1 : i;
    double u = red - (double)i * r->h;
    const double *k = r->rows + 36 * i;
    double head = ((k[2] * u + k[11]) * u + k[20]) * u + k[29];
    out[0] = r->closed ? head + lap * r->turn : head;
    return 0;
}
"""

_CALLS = r"""
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

typedef int64_t (*point_fn)(const void *, double, double, double, int64_t, double, double,
                            double *);
typedef int64_t (*heading_fn)(const void *, double, double *);

/* project_point(fn, road, x, y, s, max_iter, tol, max_step): (s, e_c, e_l, ok) of the
   kernel fn (pmpc_project_point) on the road struct, or None where it returns nonzero */
static PyObject *project_point(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    if (n != 8) {
        PyErr_SetString(PyExc_TypeError, "project_point takes 8 arguments");
        return NULL;
    }
    point_fn fn = (point_fn)PyLong_AsVoidPtr(a[0]);
    const void *road = PyLong_AsVoidPtr(a[1]);
    double x = PyFloat_AsDouble(a[2]), y = PyFloat_AsDouble(a[3]), s = PyFloat_AsDouble(a[4]);
    long long it = PyLong_AsLongLong(a[5]);
    double tol = PyFloat_AsDouble(a[6]), step = PyFloat_AsDouble(a[7]), out[4];
    if (PyErr_Occurred()) return NULL;
    if (fn(road, x, y, s, it, tol, step, out)) Py_RETURN_NONE;
    return Py_BuildValue("dddO", out[0], out[1], out[2], out[3] != 0.0 ? Py_True : Py_False);
}

/* heading_point(fn, road, s): the kernel fn's (pmpc_heading_point) heading, or None */
static PyObject *heading_point(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    if (n != 3) {
        PyErr_SetString(PyExc_TypeError, "heading_point takes 3 arguments");
        return NULL;
    }
    heading_fn fn = (heading_fn)PyLong_AsVoidPtr(a[0]);
    const void *road = PyLong_AsVoidPtr(a[1]);
    double s = PyFloat_AsDouble(a[2]), out;
    if (PyErr_Occurred()) return NULL;
    if (fn(road, s, &out)) Py_RETURN_NONE;
    return PyFloat_FromDouble(out);
}

/* project_point_heading(fn, heading_fn, road, x, y, s, max_iter, tol, max_step):
   (s, e_c, e_l, ok, heading) of the kernels fn (pmpc_project_point) and heading_fn
   (pmpc_heading_point, at that s; None where it returns nonzero), or None where fn does */
static PyObject *project_point_heading(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    if (n != 9) {
        PyErr_SetString(PyExc_TypeError, "project_point_heading takes 9 arguments");
        return NULL;
    }
    point_fn fn = (point_fn)PyLong_AsVoidPtr(a[0]);
    heading_fn head_fn = (heading_fn)PyLong_AsVoidPtr(a[1]);
    const void *road = PyLong_AsVoidPtr(a[2]);
    double x = PyFloat_AsDouble(a[3]), y = PyFloat_AsDouble(a[4]), s = PyFloat_AsDouble(a[5]);
    long long it = PyLong_AsLongLong(a[6]);
    double tol = PyFloat_AsDouble(a[7]), step = PyFloat_AsDouble(a[8]), out[4], head;
    if (PyErr_Occurred()) return NULL;
    if (fn(road, x, y, s, it, tol, step, out)) Py_RETURN_NONE;
    if (head_fn(road, out[0], &head))
        return Py_BuildValue("dddOO", out[0], out[1], out[2],
                             out[3] != 0.0 ? Py_True : Py_False, Py_None);
    return Py_BuildValue("dddOd", out[0], out[1], out[2], out[3] != 0.0 ? Py_True : Py_False,
                         head);
}

typedef int64_t (*table_fn)(const void *, const double *, double *);

/* frame_table(fn, road, s, work, out): s (n floats, any stride) copied into work (n
   contiguous floats at that address), then the kernel fn (pmpc_frame_table) into out
   (n x 13, contiguous); whether it succeeded */
static PyObject *frame_table(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    if (n != 5) {
        PyErr_SetString(PyExc_TypeError, "frame_table takes 5 arguments");
        return NULL;
    }
    table_fn fn = (table_fn)PyLong_AsVoidPtr(a[0]);
    const void *road = PyLong_AsVoidPtr(a[1]);
    double *work = (double *)PyLong_AsVoidPtr(a[3]);
    if (PyErr_Occurred()) return NULL;
    Py_buffer s, out;
    if (PyObject_GetBuffer(a[2], &s, PyBUF_STRIDES | PyBUF_FORMAT) < 0) return NULL;
    if (PyObject_GetBuffer(a[4], &out, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyBuffer_Release(&s);
        return NULL;
    }
    PyObject *ok = NULL;
    if (s.ndim != 1 || s.itemsize != 8 || strcmp(s.format, "d") != 0 || out.itemsize != 8
            || strcmp(out.format, "d") != 0 || out.len != s.shape[0] * 13 * 8) {
        PyErr_SetString(PyExc_ValueError, "frame_table: float64 s (n,) and out (n, 13)");
    } else {
        for (Py_ssize_t i = 0; i < s.shape[0]; ++i)
            work[i] = *(double *)((char *)s.buf + i * s.strides[0]);
        ok = fn(road, work, (double *)out.buf) ? Py_False : Py_True;
        Py_INCREF(ok);
    }
    PyBuffer_Release(&s);
    PyBuffer_Release(&out);
    return ok;
}

/* a float64 buffer of `count` entries, C-contiguous (writable if `out`); 0 or -1 with an
   exception set */
static int get_doubles(PyObject *obj, Py_buffer *b, Py_ssize_t count, int out,
                       const char *what) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (out ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, b, flags) < 0) return -1;
    if (b->itemsize != 8 || strcmp(b->format, "d") != 0 || b->len != count * 8) {
        PyBuffer_Release(b);
        PyErr_Format(PyExc_ValueError, "%s: expected %zd contiguous float64", what, count);
        return -1;
    }
    return 0;
}

typedef int64_t (*near_fn)(const void *, const double *, const double *, int64_t, double,
                           double, double *, double *, double *, double *);

/* project_near(fn, road, n, pts, s_guess, max_iter, tol, max_step, out, tab): the kernel
   fn (pmpc_project_near) on the road struct (of n points) from pts (n x 2) and s_guess (n)
   into out (3 x n: s, e_c, e_l) and tab (n x 13); whether every point converged */
static PyObject *project_near(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    if (n != 10) {
        PyErr_SetString(PyExc_TypeError, "project_near takes 10 arguments");
        return NULL;
    }
    near_fn fn = (near_fn)PyLong_AsVoidPtr(a[0]);
    const void *road = PyLong_AsVoidPtr(a[1]);
    Py_ssize_t np_ = PyLong_AsSsize_t(a[2]);
    long long it = PyLong_AsLongLong(a[5]);
    double tol = PyFloat_AsDouble(a[6]), step = PyFloat_AsDouble(a[7]);
    if (PyErr_Occurred()) return NULL;
    Py_buffer b[4];
    const Py_ssize_t count[4] = {2 * np_, np_, 3 * np_, 13 * np_};
    const int slot[4] = {3, 4, 8, 9};
    int got = 0;
    for (; got < 4; ++got)
        if (get_doubles(a[slot[got]], &b[got], count[got], got >= 2, "project_near") < 0)
            break;
    PyObject *ok = NULL;
    if (got == 4) {
        double *out = (double *)b[2].buf;
        ok = fn(road, (const double *)b[0].buf, (const double *)b[1].buf, it, tol, step,
                out, out + np_, out + 2 * np_, (double *)b[3].buf) ? Py_False : Py_True;
        Py_INCREF(ok);
    }
    while (got-- > 0) PyBuffer_Release(&b[got]);
    return ok;
}

typedef struct {  /* the resample kernel's (_RESAMPLE) */
    int64_t n, m;
    double dt;
    const double *u, *beyond, *tail_var;
    const double *xp, *s, *var, *ec;
    double *out;
} resample_t;
typedef void (*resample_fn)(const resample_t *);

/* resample(fn, dt, u, beyond, tail_var, xp, s, var, ec, out): the kernel fn
   (pmpc_resample) on u, beyond, tail_var (n) and xp, s, var, ec (m >= 2) into out (3 x n) */
static PyObject *resample(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    if (n != 10) {
        PyErr_SetString(PyExc_TypeError, "resample takes 10 arguments");
        return NULL;
    }
    resample_fn fn = (resample_fn)PyLong_AsVoidPtr(a[0]);
    double dt = PyFloat_AsDouble(a[1]);
    if (PyErr_Occurred()) return NULL;
    Py_buffer b[8];
    int got = 0;
    for (; got < 8; ++got) {
        if (PyObject_GetBuffer(a[2 + got], &b[got],
                               PyBUF_C_CONTIGUOUS | PyBUF_FORMAT
                               | (got == 7 ? PyBUF_WRITABLE : 0)) < 0)
            break;
        if (b[got].itemsize != 8 || strcmp(b[got].format, "d") != 0) {
            PyBuffer_Release(&b[got]);
            PyErr_SetString(PyExc_ValueError, "resample: float64 arrays");
            break;
        }
    }
    PyObject *res = NULL;
    if (got == 8) {
        Py_ssize_t rn = b[0].len / 8, rm = b[3].len / 8;
        if (rm < 2 || b[1].len != b[0].len || b[2].len != b[0].len || b[4].len != b[3].len
                || b[5].len != b[3].len || b[6].len != b[3].len || b[7].len != 3 * b[0].len) {
            PyErr_SetString(PyExc_ValueError, "resample: u, beyond, tail_var (n), xp, s, "
                            "var, ec (m >= 2) and out (3 n)");
        } else {
            resample_t q = {rn, rm, dt, b[0].buf, b[1].buf, b[2].buf, b[3].buf, b[4].buf,
                            b[5].buf, b[6].buf, b[7].buf};
            fn(&q);
            res = Py_None;
            Py_INCREF(res);
        }
    }
    while (got-- > 0) PyBuffer_Release(&b[got]);
    return res;
}

static PyMethodDef methods[] = {
    {"frame_table", (PyCFunction)(void (*)(void))frame_table, METH_FASTCALL, NULL},
    {"project_near", (PyCFunction)(void (*)(void))project_near, METH_FASTCALL, NULL},
    {"resample", (PyCFunction)(void (*)(void))resample, METH_FASTCALL, NULL},
    {"project_point", (PyCFunction)(void (*)(void))project_point, METH_FASTCALL, NULL},
    {"heading_point", (PyCFunction)(void (*)(void))heading_point, METH_FASTCALL, NULL},
    {"project_point_heading", (PyCFunction)(void (*)(void))project_point_heading,
     METH_FASTCALL, NULL},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "pmpc_road_calls", NULL, -1, methods};

PyMODINIT_FUNC PyInit_pmpc_road_calls(void) { return PyModule_Create(&module); }
"""

_CALLS_MODULE: list = []  # [module or None] once tried


def _calls():
    """The extension module that calls the point kernels with Python floats and the frame
    kernel with NumPy arrays (≈ 0.2 µs instead of ctypes' ≈ 1 µs per call), or None (no
    compiler or no Python headers)."""
    if not _CALLS_MODULE:
        _CALLS_MODULE.append(compiled_extension("pmpc_road_calls", _CALLS))
    return _CALLS_MODULE[0]

_RESAMPLE = r"""
#ifdef __clang__
#pragma clang fp contract(off)
#else
#pragma GCC optimize("fp-contract=off")
#endif
#include <math.h>
#include <stdint.h>

/* np.interp(x, xp, fp) at one x (xp increasing, len >= 2), NumPy's operations */
static double interp(double x, const double *xp, const double *fp, int64_t len) {
    if (isnan(x)) return x;
    if (x > xp[len - 1]) return fp[len - 1];
    if (x < xp[0]) return fp[0];
    int64_t lo = 0, hi = len;
    while (lo < hi) {
        int64_t mid = lo + ((hi - lo) >> 1);
        if (x >= xp[mid]) lo = mid + 1;
        else hi = mid;
    }
    int64_t j = lo - 1;
    if (j == len - 1 || xp[j] == x) return fp[j];
    double slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
    double v = slope * (x - xp[j]) + fp[j];
    if (isnan(v)) {
        v = slope * (x - xp[j + 1]) + fp[j + 1];
        if (isnan(v) && fp[j] == fp[j + 1]) v = fp[j];
    }
    return v;
}

typedef struct {
    int64_t n, m;           /* receiver nodes, message nodes */
    double dt;              /* message node spacing [s] */
    const double *u, *beyond, *tail_var;  /* (n) */
    const double *xp, *s, *var, *ec;      /* (m) */
    double *out;            /* (3, n): s, sigma_s, e_c */
} resample_t;

/* neighbour.reconstruct's re-sampling of s, var, e_c (at the message's nodes xp) at the
   receiver's u; v_last from the last two nodes */
void pmpc_resample(const resample_t *q) {
    int64_t n = q->n, m = q->m;
    const double *s = q->s;
    double v_last = (s[m - 1] - s[m - 2]) / q->dt;
    v_last = 0.0 > v_last ? 0.0 : v_last;
    for (int64_t i = 0; i < n; ++i) {
        q->out[i] = interp(q->u[i], q->xp, s, m) + v_last * q->beyond[i];
        q->out[n + i] = sqrt(interp(q->u[i], q->xp, q->var, m) + q->tail_var[i]);
        q->out[2 * n + i] = interp(q->u[i], q->xp, q->ec, m);
    }
}
"""

_P = ctypes.c_void_p


class _Road(ctypes.Structure):
    _fields_ = [("n", ctypes.c_int64), ("m", ctypes.c_int64), ("closed", ctypes.c_int64),
                ("length", ctypes.c_double), ("inv_length", ctypes.c_double),
                ("h", ctypes.c_double), ("inv_h", ctypes.c_double), ("m1", ctypes.c_double),
                ("turn", ctypes.c_double), ("wl", ctypes.c_double), ("wr", ctypes.c_double),
                ("rows", _P), ("coeffs", _P), ("extra", _P), ("s", _P), ("s_new", _P),
                ("step", _P), ("kappa", _P)]




def load(n: int, frame_fn: ca.Function):
    """The kernels for frames of ``n`` points (``frame_fn``: the uncompiled CasADi frame
    of :func:`~platoonmpc.road.centerline._frame_function`), or None without a compiler."""
    if os.environ.get("PLATOONMPC_NO_CODEGEN") == "1":  # not even CasADi's source
        return None
    return compiled_c_once(
        f"pmpc_road_kernels{n}",
        lambda: casadi_source(frame_fn) + _KERNELS.replace("FRAME_SYMBOL", frame_fn.name()),
        _declare_kernels)


def _declare_kernels(lib) -> None:
    lib.pmpc_frame_table.argtypes = [_P, _P, _P]
    lib.pmpc_frame_table.restype = ctypes.c_int64
    lib.pmpc_project_near.argtypes = [_P, _P, _P, ctypes.c_int64, ctypes.c_double,
                                      ctypes.c_double, _P, _P, _P, _P]
    lib.pmpc_project_near.restype = ctypes.c_int64
    lib.pmpc_project_point.argtypes = [_P, ctypes.c_double, ctypes.c_double,
                                       ctypes.c_double, ctypes.c_int64, ctypes.c_double,
                                       ctypes.c_double, _P]
    lib.pmpc_project_point.restype = ctypes.c_int64
    lib.pmpc_heading_point.argtypes = [_P, ctypes.c_double, _P]
    lib.pmpc_heading_point.restype = ctypes.c_int64


class RoadKernels:
    """The kernels' state for one road (its spline table, constant corridor widths) and
    ``n`` points, with its own work buffers (one per road object and thread, as the
    compiled frame's buffers are).

    Parameters
    ----------
    lib : ctypes library from :func:`load`
    fit : ArcSpline
        The road's arc-length spline.
    n : int
        Points per call.
    wl, wr : float
        Constant corridor widths [m].
    """

    def __init__(self, lib, fit, n: int, wl: float, wr: float):
        self.lib, self.n = lib, n
        self._rows = fit.rows_table  # kept alive: the struct points into it
        self._work = [np.zeros((n, 36)), np.zeros((n, 5))] + [np.zeros(n) for _ in range(4)]
        r = self._r = _Road()
        r.n, r.m, r.closed = n, fit.m, int(fit.closed)
        r.length, r.inv_length, r.h, r.inv_h = fit.length, 1.0 / fit.length, fit.h, 1.0 / fit.h
        r.m1, r.turn, r.wl, r.wr = float(fit.m - 1), fit.turn, float(wl), float(wr)
        r.rows = self._rows.ctypes.data
        for name, arr in zip(("coeffs", "extra", "s", "s_new", "step", "kappa"), self._work):
            setattr(r, name, arr.ctypes.data)
        self._ref = ctypes.byref(r)
        self._point = (ctypes.c_double * 4)()
        self._pp = ctypes.addressof(self._point)
        self._tab = np.empty((n, 13))
        self._out = np.empty((3, n))
        self._pts = np.empty((n, 2))
        self._guess = np.empty(n)
        self._ptrs = tuple(a.ctypes.data for a in (self._tab, self._out[0], self._out[1],
                                                     self._out[2], self._pts, self._guess))
        # the point kernels called from the extension module with Python floats, if compiled
        self._calls = _calls()
        self._point_fns = tuple(ctypes.cast(f, _P).value for f in (
            lib.pmpc_project_point, lib.pmpc_heading_point, lib.pmpc_frame_table,
            lib.pmpc_project_near))
        self._addr = ctypes.addressof(r)

    def project_point(self, x: float, y: float, s: float, max_iter: int, tol: float,
                      max_step: float):
        """``Centerline._newton_point``'s ``(s, e_c, e_l, ok)`` in floats, or None where
        its Python would raise."""
        if self._calls is not None:
            return self._calls.project_point(self._point_fns[0], self._addr, x, y, s,
                                             max_iter, tol, max_step)
        pt = self._point
        if self.lib.pmpc_project_point(self._ref, x, y, s, max_iter, tol, max_step, self._pp):
            return None
        return pt[0], pt[1], pt[2], pt[3] != 0.0

    def project_point_heading(self, x: float, y: float, s: float, max_iter: int, tol: float,
                              max_step: float):
        """:meth:`project_point`'s ``(s, e_c, e_l, ok)`` and :meth:`heading_point` at that
        ``s`` (None where it would be) in one call; None where the first would be, or
        without the extension module."""
        if self._calls is None:
            return None
        return self._calls.project_point_heading(self._point_fns[0], self._point_fns[1],
                                                 self._addr, x, y, s, max_iter, tol, max_step)

    def heading_point(self, s: float) -> float | None:
        """``Centerline.heading_point``'s heading in floats, or None where its Python
        would raise."""
        if self._calls is not None:
            return self._calls.heading_point(self._point_fns[1], self._addr, s)
        if self.lib.pmpc_heading_point(self._ref, s, self._pp):
            return None
        return self._point[0]

    def frame_table(self, s: np.ndarray) -> np.ndarray | None:
        """The frame table (n, 13) at ``s`` (n floats), a new array; None on a NaN."""
        if self._calls is not None and s.dtype == np.float64:
            out = np.empty((self.n, 13))
            ok = self._calls.frame_table(self._point_fns[2], self._addr, s, self._ptrs[5], out)
            return out if ok else None
        self._guess[:] = s
        if self.lib.pmpc_frame_table(self._ref, self._ptrs[5], self._ptrs[0]):
            return None
        return self._tab.copy()

    def project_near(self, xy: np.ndarray, s_guess: np.ndarray, max_iter: int, tol: float,
                     max_step: float, frame: bool = True):
        """``(s, e_c, e_l, frame table)`` of the warm projection (new arrays; ``s`` not
        yet wrapped on a closed path; the table None unless ``frame``), or None when a
        point did not converge."""
        if self._calls is not None:  # xy and s_guess in place (C-contiguous float64)
            out = np.empty((3, self.n))
            tab = np.empty((self.n, 13)) if frame else self._tab
            try:
                ok = self._calls.project_near(self._point_fns[3], self._addr, self.n, xy,
                                              s_guess, max_iter, tol, max_step, out, tab)
            except (TypeError, ValueError, BufferError):  # other arrays: copied below
                pass
            else:
                return (out[0], out[1], out[2], tab if frame else None) if ok else None
        self._pts[...] = xy
        self._guess[:] = s_guess
        p = self._ptrs
        if self.lib.pmpc_project_near(self._ref, p[4], p[5], max_iter, tol, max_step,
                                      p[1], p[2], p[3], p[0]):
            return None
        out = self._out.copy()
        return out[0], out[1], out[2], self._tab.copy() if frame else None


_RESAMPLER: list = []  # [library or None] once tried


class _Resample(ctypes.Structure):
    _fields_ = [("n", ctypes.c_int64), ("m", ctypes.c_int64), ("dt", ctypes.c_double)] + \
        [(name, _P) for name in ("u", "beyond", "tail_var", "xp", "s", "var", "ec", "out")]


class _ResampleWork:
    """Persistent buffers of :func:`resample` for n receiver and m message nodes."""

    def __init__(self, n: int, m: int):
        self.q = q = _Resample()
        q.n, q.m = n, m
        self.arrays = {name: np.zeros(size) for name, size in
                       (("u", n), ("beyond", n), ("tail_var", n), ("xp", m), ("s", m),
                        ("var", m), ("ec", m), ("out", 3 * n))}
        for name, arr in self.arrays.items():
            setattr(q, name, arr.ctypes.data)
        self.u, self.beyond, self.tail_var, self.xp, self.s, self.var, self.ec, self.out = \
            self.arrays.values()
        self.ref = ctypes.byref(q)
        self.last = (None, None, None, None)  # the node arrays copied in last


_WORK = threading.local()  # per thread: {(n, m): _ResampleWork}


def _declare_resample(lib) -> None:
    lib.pmpc_resample.argtypes = [_P]
    lib.pmpc_resample.restype = None


_RESAMPLE_CALL: list = []  # [the extension's resample, the kernel's address] if both


def _resampler():
    if not _RESAMPLER:
        lib = compiled_c_once("pmpc_resample", _RESAMPLE, _declare_resample)
        calls = _calls() if lib is not None else None
        if calls is not None:
            _RESAMPLE_CALL[:] = calls.resample, ctypes.cast(lib.pmpc_resample, _P).value
        _RESAMPLER.append(lib)
    return _RESAMPLER[0]


def resample(u, beyond, tail_var, nodes, s, var, e_c, dt: float):
    """``(s_out, sigma_s, e_c_out)`` of :func:`~platoonmpc.platoon.neighbour.reconstruct`'s
    re-sampling, new arrays (``u``, ``beyond``, ``tail_var``: at the receiver's nodes;
    ``s``, ``var``, ``e_c``: at the message's ``nodes``, 2 or more); None without a
    compiler."""
    lib = _RESAMPLER[0] if _RESAMPLER else _resampler()
    if lib is None:
        return None
    n, m = u.size, nodes.size
    if _RESAMPLE_CALL:  # the arrays in place (C-contiguous float64), into a new output
        out = np.empty((3, n))
        try:
            _RESAMPLE_CALL[0](_RESAMPLE_CALL[1], dt, u, beyond, tail_var, nodes, s, var, e_c,
                              out)
        except (TypeError, ValueError, BufferError):  # other arrays: copied below
            pass
        else:
            return out[0], out[1], out[2]
    try:
        w = _WORK.by_size[(n, m)]
    except AttributeError:
        _WORK.by_size = {}
        w = _WORK.by_size[(n, m)] = _ResampleWork(n, m)
    except KeyError:
        w = _WORK.by_size[(n, m)] = _ResampleWork(n, m)
    if w.last[0] is not u or w.last[1] is not beyond or w.last[2] is not tail_var \
            or w.last[3] is not nodes:  # the memoised node arrays of the last call, mostly
        w.u[:], w.beyond[:], w.tail_var[:], w.xp[:] = u, beyond, tail_var, nodes
        w.last = (u, beyond, tail_var, nodes)
    w.s[:], w.var[:], w.ec[:] = s, var, e_c
    w.q.dt = dt
    lib.pmpc_resample(w.ref)
    out = w.out.reshape(3, n).copy()
    return out[0], out[1], out[2]
