"""Native kernel of the radars' true returns on one scene (:func:`true_returns`).

:func:`~platoonmpc.estimation.radar.scene_returns` asks every follower's radar for its
return on the same true scene, each a loop of Python float operations over the other cars
(≈ 5 µs per radar in a 5-car platoon, ≈ 20 µs of the world's ≈ 60 µs per car and step).
Here the whole scene is one C call of an extension module built at first use by
:func:`platoonmpc.codegen.compiled_extension` (cached): the noise-free return of every
radar, :meth:`~platoonmpc.estimation.radar.Radar.true_return` for each (the noise, drawn
from the radars' own generators, stays in Python). Where it cannot be built (no compiler,
no Python headers) :func:`true_returns` returns None and the caller runs its Python path,
the reference.

**The same numbers.** The kernel does the Python path's float operations in its order,
with floating-point contraction off (no fused multiply-adds: Python's arithmetic rounds
every product), and the functions Python's ``math`` calls: the C library's ``sin``,
``cos`` and ``atan2`` (through pointers, so the compiler neither merges a pair into
``sincos`` nor substitutes its own; on the finite values the kernel takes, C99's
``atan2`` and Python's agree, signed zeros included), and the distance
``sqrt(a² + b²)`` of :func:`~platoonmpc.estimation.radar._norm` (the Python path does not
use ``math.hypot``, whose algorithm is CPython's own and changes between versions).
The builtins ``min``, ``max`` and ``abs`` with their tie rules (the first argument kept on a tie, so a signed zero is kept as there), the
candidates sorted by (lower bound, order) as ``list.sort`` sorts the tuples, the search
stopped at the same bound. A scene the kernel does not take (a state not of 6 numbers, a
value not finite or beyond 1e100 m, where Python's operations could overflow or raise) is
left to the Python path, which decides. tests/estimation/test_radar_native.py compares
both paths bit for bit on random scenes.
"""

from __future__ import annotations

import sys

from ..codegen import compiled_extension

_SOURCE = r"""
#ifdef __clang__
#pragma clang fp contract(off)
#else
#pragma GCC optimize("fp-contract=off")
#endif
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <float.h>
#include <stdlib.h>
#include <string.h>

static double (*volatile SIN)(double) = sin;  /* never merged into sincos, never inlined */
static double (*volatile COS)(double) = cos;
static double (*volatile ATAN2)(double, double) = atan2;

/* radar._norm(a, b): sqrt(a a + b b), every operation rounded as Python's */
static inline double norm2(double a, double b) { return sqrt(a * a + b * b); }

/* builtins max(a, b), min(a, b): the first argument unless the second is greater/less */
static inline double py_max(double a, double b) { return b > a ? b : a; }
static inline double py_min(double a, double b) { return b < a ? b : a; }

typedef struct { double half, reach, cos_half, sin_half; } cone_t;
typedef struct { double mx, reach, path_hw, min_speed; int ncones; cone_t cones[2]; } geom_t;

/* Radar._ray_entry: 1 and *t, or 0 (None) */
static int ray_entry(double qx, double qy, double dx, double dy, double hl, double hw,
                     double *t_out) {
    double lo = 0.0, hi = INFINITY;
    double q3[2] = {qx, qy}, d3[2] = {dx, dy}, h3[2] = {hl, hw};
    for (int i = 0; i < 2; ++i) {
        double q = q3[i], d = d3[i], h = h3[i];
        if (fabs(d) < 1e-15) {
            if (fabs(q) > h) return 0;
            continue;
        }
        double t1 = (-h - q) / d, t2 = (h - q) / d;
        if (t1 > t2) { double tmp = t1; t1 = t2; t2 = tmp; }
        lo = py_max(lo, t1);
        hi = py_min(hi, t2);
        if (lo > hi) return 0;
    }
    *t_out = lo;
    return 1;
}

/* _nearest_in_fov: 1 and out = (distance, x, y), or 0 (None) */
static int nearest_in_fov(double xc, double yc, double ct, double st, double hl, double hw,
                          const geom_t *g, double *out) {
    double qx = -(ct * xc + st * yc), qy = st * xc - ct * yc;
    double nx = py_min(py_max(qx, -hl), hl), ny = py_min(py_max(qy, -hw), hw);
    double px = xc + ct * nx - st * ny, py = yc + st * nx + ct * ny;
    double d0 = norm2(px, py);
    int have_best = 0;
    for (int c = 0; c < g->ncones; ++c) {
        const cone_t *cn = g->cones + c;
        double cand[3];
        int have = 0;
        if (d0 == 0.0 || (px > 0.0 && fabs(ATAN2(py, px)) <= cn->half)) {
            cand[0] = d0; cand[1] = px; cand[2] = py;
            have = 1;
        } else {
            for (int k = 0; k < 2; ++k) {
                double ux = cn->cos_half, uy = k == 0 ? cn->sin_half : -1.0 * cn->sin_half, t;
                if (ray_entry(qx, qy, ct * ux + st * uy, -st * ux + ct * uy, hl, hw, &t)
                        && (!have || t < cand[0])) {
                    cand[0] = t; cand[1] = t * ux; cand[2] = t * uy;
                    have = 1;
                }
            }
        }
        if (have && cand[0] <= cn->reach && (!have_best || cand[0] < out[0])) {
            out[0] = cand[0]; out[1] = cand[1]; out[2] = cand[2];
            have_best = 1;
        }
    }
    return have_best;
}

/* Radar._in_path */
static int in_path(double xc, double yc, double dpsi, double hl, double hw, double kappa,
                   double path_hw) {
    double e = (2.0 * yc - kappa * (xc * xc + yc * yc)) / (
        1.0 + norm2(kappa * xc, 1.0 - kappa * yc));
    double rel = dpsi - ATAN2(kappa * xc, 1.0 - kappa * yc);
    double extent = fabs(SIN(rel)) * hl + fabs(COS(rel)) * hw;
    return fabs(e) <= path_hw + extent;
}

typedef struct { double lower, xc, yc; Py_ssize_t k, j; } cand_t;

/* Radar.true_return of radar i (geometry g) on the scene (n states of 6, half sizes, the
   bodies' half-diagonals): 1 and out = (range, rate, azimuth), or 0 (None) */
static int true_return(Py_ssize_t i, const geom_t *g, Py_ssize_t n, const double *S,
                       const double *hl, const double *hw, const double *rb, cand_t *ahead,
                       double *out) {
    const double *e = S + 6 * i;
    double phi = e[2], vx = e[3], vy = e[4], om = e[5];
    double c = COS(phi), s = SIN(phi), mx = g->mx;
    double xs = e[0] + c * mx, ys = e[1] + s * mx, reach = g->reach;
    Py_ssize_t m = 0, k = 0;
    for (Py_ssize_t j = 0; j < n; ++j) {
        if (j == i) continue;
        const double *t = S + 6 * j;
        double dx = t[0] - xs, dy = t[1] - ys;
        double xc = c * dx + s * dy, yc = -s * dx + c * dy;
        /* behind, or beyond reach by one coordinate alone, which spares the far cars'
           norm: norm2 is within 1e-12 of the exact norm, so at least each
           |coordinate| (1 - 1e-12), and so is the bound (rounding is monotone) */
        if (xc + rb[j] <= 0.0 || fabs(xc) * (1.0 - 1e-12) - rb[j] > reach
                || fabs(yc) * (1.0 - 1e-12) - rb[j] > reach) {
            ++k;
            continue;
        }
        double lower = norm2(xc, yc) - rb[j];
        if (!(lower > reach)) {
            /* insertion by (lower, k): list.sort of the tuples (no NaN here: finite input) */
            Py_ssize_t p = m;
            while (p > 0 && ahead[p - 1].lower > lower) { ahead[p] = ahead[p - 1]; --p; }
            ahead[p].lower = lower; ahead[p].xc = xc; ahead[p].yc = yc;
            ahead[p].k = k; ahead[p].j = j;
            ++m;
        }
        ++k;
    }
    /* Radar._nearest */
    double kappa = om / py_max(vx, g->min_speed);
    int have = 0;
    double b_rng = 0, b_px = 0, b_py = 0, b_xc = 0, b_yc = 0, b_ct = 0, b_st = 0;
    Py_ssize_t b_k = 0, b_j = 0;
    for (Py_ssize_t a = 0; a < m; ++a) {
        const cand_t *cd = ahead + a;
        double lower = cd->lower;
        if (have && lower - 1e-9 * (1.0 + fabs(lower)) > b_rng) break;
        const double *t = S + 6 * cd->j;
        double dpsi = t[2] - phi;
        double ct = COS(dpsi), st = SIN(dpsi);
        if (!in_path(cd->xc, cd->yc, dpsi, hl[cd->j], hw[cd->j], kappa, g->path_hw)) continue;
        double near[3];
        if (!nearest_in_fov(cd->xc, cd->yc, ct, st, hl[cd->j], hw[cd->j], g, near)) continue;
        if (!have || near[0] < b_rng || (near[0] == b_rng && cd->k < b_k)) {
            have = 1;
            b_rng = near[0]; b_k = cd->k; b_px = near[1]; b_py = near[2];
            b_xc = cd->xc; b_yc = cd->yc; b_ct = ct; b_st = st; b_j = cd->j;
        }
    }
    if (!have) return 0;
    double ux, uy;
    if (b_rng > 0.0) { ux = b_px / b_rng; uy = b_py / b_rng; }
    else { ux = 1.0; uy = 0.0; }
    const double *t = S + 6 * b_j;
    double vxt = t[3], vyt = t[4], omt = t[5];
    double rx = b_px - b_xc, ry = b_py - b_yc;
    double vtx = vxt * b_ct - vyt * b_st - omt * ry;
    double vty = vxt * b_st + vyt * b_ct + omt * rx;
    double vsx = vx, vsy = vy + om * mx;
    out[0] = b_rng;
    out[1] = (vtx - vsx) * ux + (vty - vsy) * uy;
    out[2] = ATAN2(b_py, b_px);
    return 1;
}

/* a finite number within 1e100: beyond, Python's operations may overflow or raise */
static int tame(double v) { return isfinite(v) && fabs(v) <= 1e100; }

/* n floats of obj (a float64 buffer or a sequence of numbers) into out; 0 if not n, -1 on
   an error (set) */
static int read_floats(PyObject *obj, Py_ssize_t n, double *out) {
    if (PyObject_CheckBuffer(obj)) {
        Py_buffer b;
        if (PyObject_GetBuffer(obj, &b, PyBUF_STRIDES | PyBUF_FORMAT) == 0) {
            int ok = b.ndim == 1 && b.itemsize == 8 && b.format && strcmp(b.format, "d") == 0
                     && b.shape[0] == n;
            if (ok)
                for (Py_ssize_t i = 0; i < n; ++i)
                    out[i] = *(double *)((char *)b.buf + i * b.strides[0]);
            PyBuffer_Release(&b);
            if (ok) return 1;
        } else {
            PyErr_Clear();
        }
    }
    PyObject *seq = PySequence_Fast(obj, "");
    if (seq == NULL) { PyErr_Clear(); return 0; }
    int ok = PySequence_Fast_GET_SIZE(seq) == n;
    for (Py_ssize_t i = 0; ok && i < n; ++i) {
        out[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (out[i] == -1.0 && PyErr_Occurred()) { PyErr_Clear(); ok = 0; }
    }
    Py_DECREF(seq);
    return ok;
}

/* true_returns(states, bodies, geoms): a list of n entries, None (no radar or nothing in
   path) or the tuple (range, rate rate, azimuth) of car i's radar of geometry geoms[i]
   (a tuple (mount x, reach, path half-width, course speed floor, then per cone: half
   angle, range, cos, sin)); None for a scene it does not take */
static PyObject *true_returns(PyObject *self, PyObject *const *a, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "true_returns takes 3 arguments");
        return NULL;
    }
    PyObject *states = PySequence_Fast(a[0], "states: a sequence");
    if (states == NULL) return NULL;
    PyObject *bodies = PySequence_Fast(a[1], "bodies: a sequence");
    if (bodies == NULL) { Py_DECREF(states); return NULL; }
    PyObject *geoms = PySequence_Fast(a[2], "geoms: a sequence");
    if (geoms == NULL) { Py_DECREF(states); Py_DECREF(bodies); return NULL; }
    Py_ssize_t n = PySequence_Fast_GET_SIZE(states);
    PyObject *result = NULL;
    char *mem = NULL;
    if (PySequence_Fast_GET_SIZE(bodies) != n || PySequence_Fast_GET_SIZE(geoms) != n)
        goto decline;
    mem = malloc((size_t)(n > 0 ? n : 1) * (9 * sizeof(double) + sizeof(cand_t)));
    if (mem == NULL) { PyErr_NoMemory(); goto done; }
    double *S = (double *)mem, *hl = S + 6 * n, *hw = hl + n, *rb = hw + n;
    cand_t *ahead = (cand_t *)(rb + n);
    for (Py_ssize_t i = 0; i < n; ++i) {
        double body[2];
        if (read_floats(PySequence_Fast_GET_ITEM(states, i), 6, S + 6 * i) != 1
                || read_floats(PySequence_Fast_GET_ITEM(bodies, i), 2, body) != 1)
            goto decline;
        for (int q = 0; q < 6; ++q) if (!tame(S[6 * i + q])) goto decline;
        if (!tame(body[0]) || !tame(body[1])) goto decline;
        hl[i] = 0.5 * body[0];
        hw[i] = 0.5 * body[1];
        rb[i] = norm2(hl[i], hw[i]);
    }
    result = PyList_New(n);
    if (result == NULL) goto done;
    for (Py_ssize_t i = 0; i < n; ++i) {
        PyObject *gi = PySequence_Fast_GET_ITEM(geoms, i), *item;
        if (gi == Py_None) {
            Py_INCREF(Py_None);
            PyList_SET_ITEM(result, i, Py_None);
            continue;
        }
        double gv[12];
        Py_ssize_t len = PyTuple_Check(gi) ? PyTuple_GET_SIZE(gi) : 0;
        if (len != 8 && len != 12) goto decline_result;
        for (Py_ssize_t q = 0; q < len; ++q) {
            gv[q] = PyFloat_AsDouble(PyTuple_GET_ITEM(gi, q));
            if (gv[q] == -1.0 && PyErr_Occurred()) { PyErr_Clear(); goto decline_result; }
        }
        geom_t g = {gv[0], gv[1], gv[2], gv[3], (int)(len - 4) / 4,
                    {{gv[4], gv[5], gv[6], gv[7]}, {0, 0, 0, 0}}};
        if (len == 12) { g.cones[1].half = gv[8]; g.cones[1].reach = gv[9];
                         g.cones[1].cos_half = gv[10]; g.cones[1].sin_half = gv[11]; }
        double out[3];
        if (true_return(i, &g, n, S, hl, hw, rb, ahead, out))
            item = Py_BuildValue("(ddd)", out[0], out[1], out[2]);
        else {
            Py_INCREF(Py_None);
            item = Py_None;
        }
        if (item == NULL) { Py_CLEAR(result); goto done; }
        PyList_SET_ITEM(result, i, item);
    }
    goto done;
decline_result:
    Py_CLEAR(result);
decline:
    Py_INCREF(Py_None);
    result = Py_None;
done:
    free(mem);
    Py_DECREF(states);
    Py_DECREF(bodies);
    Py_DECREF(geoms);
    return result;
}

static PyMethodDef methods[] = {
    {"true_returns", (PyCFunction)(void (*)(void))true_returns, METH_FASTCALL, NULL},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "pmpc_radar_scene", NULL, -1,
                                    methods};

PyMODINIT_FUNC PyInit_pmpc_radar_scene(void) { return PyModule_Create(&module); }
"""

_MODULE: list = []  # [module or None] once tried


def kernel():
    """The extension module (``true_returns``), or None: no compiler, no Python headers,
    or an interpreter other than CPython (the module is built on its C API)."""
    if not _MODULE:
        ok = sys.implementation.name == "cpython"
        _MODULE.append(compiled_extension("pmpc_radar_scene", _SOURCE) if ok else None)
    return _MODULE[0]


def true_returns(states, bodies, geometries):
    """Each car's noise-free radar return on the scene: a list of ``None`` (no radar, given
    as a None geometry, or nothing in path) and ``(range, range rate, azimuth)`` tuples;
    None where there is no kernel or it does not take the scene (the caller's Python path
    then decides). ``geometries[i]`` is car ``i``'s :attr:`Radar._geometry
    <platoonmpc.estimation.radar.Radar>` or None."""
    mod = _MODULE[0] if _MODULE else kernel()
    if mod is None:
        return None
    return mod.true_returns(states, bodies, geometries)
