"""Native kernels of the DAQP back-end's hot path: Cholesky factor, guessed active set, row check.

On the controller's QP (60 variables, 522 rows) the arithmetic of one step is small (≈ 10⁵
flops) and NumPy's per-call cost dominated: ≈ 45 small-array calls in the guessed-active-set
path (:meth:`~platoonmpc.qp.daqp_backend.DaqpSolver._on_active_set`) cost ≈ 1–3 µs each
inside the closed loop, where the plant simulation between steps evicts NumPy's code. Here
the same computations are one C function each, compiled at first use by
:func:`platoonmpc.codegen.compiled_c` (cached; no compiler: :func:`load` returns None and the
back-end keeps its NumPy path, which is the reference these kernels are tested against):

* ``pmpc_factor``: ``H = C Cᵀ`` (right-looking Cholesky, ``C`` lower, column-major as
  LAPACK's), ``fz = C⁻¹ f`` and the widened bounds ``bt = b + tol`` of the row check;
* ``pmpc_guess``: the equality-constrained QP of a guessed active set and the KKT test of
  its result on the whole QP (:meth:`DaqpSolver._on_active_set` has the mathematics),
  here also with soft rows held beyond their bounds (slack) and corrected a few times
  primal-dual active-set style;
* ``pmpc_free``: the unconstrained minimiser ``w = −C⁻ᵀ fz`` and its row check;
* ``pmpc_finish``: the solution's states ``Γ w + x̂`` and soft-row slacks;
* ``pmpc_factor_free``: the three above in one call for a QP whose guessed active set is
  empty (factor, unconstrained minimiser, and its states and slacks if it violates no
  row): the back-end's whole numerical part in the steps without an active row.

All work in the caller's persistent NumPy buffers (:class:`Workspace`); nothing allocates.
"""

from __future__ import annotations

import ctypes

import numpy as np

from ..codegen import compiled_c

SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef struct {
    int64_t n, m, k;       /* variables, rows of A, guessed rows */
    const double *H;       /* n x n, symmetric */
    double *C;             /* n x n column-major: lower Cholesky factor of H */
    const double *f;       /* n */
    double *fz;            /* n: C^-1 f */
    const double *A;       /* m x n row-major */
    const int64_t *len;    /* m: row i of A is zero from len[i] on */
    const double *b;       /* 2 (n+m): upper bounds of [w; A w], then lower ones */
    const double *tol;     /* 2 (n+m): +tol, -tol (+-inf on rows that do not depend on w) */
    double *bt;            /* 2 (n+m): b + tol */
    const double *rho1;    /* n+m: largest multiplier of a row without slack (inf: hard) */
    const double *inv_rho2;/* n+m: 1/rho2 of the soft rows' slack penalty (0: hard) */
    int64_t *P;            /* k guessed active rows in, the solution's out (n max) */
    const double *lp;      /* k: their multipliers (sign: side, > rho1: with slack) */
    int64_t max_solve;     /* equality-constrained solves allowed; out: solves used */
    double tolerance;
    double *Y;             /* n x n work: rows A_P C^-T */
    double *S;             /* n x n work */
    double *lam;           /* n out: multipliers */
    double *sg;            /* n work: sides */
    unsigned char *sl;     /* n work: slack states */
    unsigned char *mark;   /* n + m work, zero between calls */
    double *w;             /* n out */
    double *g;             /* n + m out: [w; A w] */
    int64_t *viol;         /* n + m out: violated rows */
    int64_t nviol;         /* out */
    int64_t stages, row, ng, nxs; /* N + 1, rows per stage, general rows of each, (N+1) nx */
    const double *Gam;     /* nxs x n row-major */
    const int64_t *glen;   /* nxs: row i of Gam is zero from glen[i] on */
    const double *xhat;    /* nxs */
    double *x;             /* nxs out: Gam w + xhat */
    double *slack;         /* stages x ng out */
} pmpc_qp;

/* four partial sums: independent chains the compiler can keep in one vector register */
static double dot(int64_t n, const double *a, const double *b) {
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    int64_t i = 0;
    for (; i + 4 <= n; i += 4) {
        s0 += a[i] * b[i];
        s1 += a[i + 1] * b[i + 1];
        s2 += a[i + 2] * b[i + 2];
        s3 += a[i + 3] * b[i + 3];
    }
    for (; i < n; ++i) s0 += a[i] * b[i];
    return (s0 + s1) + (s2 + s3);
}

/* y := C^-1 y (C lower, column-major) */
static void fwd(int64_t n, const double *C, double *y) {
    for (int64_t j = 0; j < n; ++j) {
        double yj = y[j];
        if (yj == 0.0) continue;
        const double *c = C + j * n;
        yj /= c[j];
        y[j] = yj;
        for (int64_t i = j + 1; i < n; ++i) y[i] -= c[i] * yj;
    }
}

/* x := C^-T x */
static void bwd(int64_t n, const double *C, double *x) {
    for (int64_t j = n - 1; j >= 0; --j) {
        const double *c = C + j * n;
        x[j] = (x[j] - dot(n - j - 1, c + j + 1, x + j + 1)) / c[j];
    }
}

/* g = [w; A w] and the rows outside bt; returns their count */
static int64_t check(pmpc_qp *q) {
    int64_t n = q->n, r = n + q->m, nv = 0;
    const double *up = q->bt, *lo = q->bt + r;
    memcpy(q->g, q->w, n * sizeof(double));
    for (int64_t i = 0; i < q->m; ++i) q->g[n + i] = dot(q->len[i], q->A + i * n, q->w);
    for (int64_t i = 0; i < r; ++i)
        if (q->g[i] > up[i] || q->g[i] < lo[i]) q->viol[nv++] = i;
    q->nviol = nv;
    return nv;
}

/* C = chol(H), fz = C^-1 f, bt = b + tol; 0, or j + 1 if the j-th pivot is not > 0 */
__attribute__((noinline)) int64_t pmpc_factor(pmpc_qp *q) {
    int64_t n = q->n, r = 2 * (n + q->m);
    double *C = q->C;
    for (int64_t i = 0; i < r; ++i) q->bt[i] = q->b[i] + q->tol[i];
    /* the upper triangle of row-major H is the lower one of column-major C (H = H^T) */
    memcpy(C, q->H, n * n * sizeof(double));
    /* in blocks of 4 columns: a block's columns first (each with the updates of the block's
       earlier ones), then each later column with the block's 4 updates in one pass; every
       entry gets the updates of the unblocked right-looking order (column j = 0, 1, ...
       in turn, each a rounded multiply-subtract), in a quarter of the passes */
    for (int64_t j0 = 0; j0 < n; j0 += 4) {
        int64_t j1 = j0 + 4 < n ? j0 + 4 : n;
        for (int64_t j = j0; j < j1; ++j) {
            double *cj = C + j * n, d = cj[j];
            if (!(d > 0.0)) return j + 1;
            d = sqrt(d);
            cj[j] = d;
            for (int64_t i = j + 1; i < n; ++i) cj[i] /= d;
            for (int64_t k = j + 1; k < j1; ++k) {
                double *ck = C + k * n, a = cj[k];
                for (int64_t i = k; i < n; ++i) ck[i] -= cj[i] * a;
            }
        }
        if (j1 - j0 == 4) {
            const double *c0 = C + j0 * n, *c1 = c0 + n, *c2 = c1 + n, *c3 = c2 + n;
            for (int64_t k = j1; k < n; ++k) {
                double *ck = C + k * n, a0 = c0[k], a1 = c1[k], a2 = c2[k], a3 = c3[k];
                for (int64_t i = k; i < n; ++i) {
                    double v = ck[i];
                    v -= c0[i] * a0;
                    v -= c1[i] * a1;
                    v -= c2[i] * a2;
                    v -= c3[i] * a3;
                    ck[i] = v;
                }
            }
        } else {
            for (int64_t j = j0; j < j1; ++j) {
                const double *cj = C + j * n;
                for (int64_t k = j1; k < n; ++k) {
                    double *ck = C + k * n, a = cj[k];
                    for (int64_t i = k; i < n; ++i) ck[i] -= cj[i] * a;
                }
            }
        }
    }
    memcpy(q->fz, q->f, n * sizeof(double));
    fwd(n, C, q->fz);
    return 0;
}

/* w = -C^-T fz and its row check; the number of violated rows */
__attribute__((noinline)) int64_t pmpc_free(pmpc_qp *q) {
    for (int64_t i = 0; i < q->n; ++i) q->w[i] = -q->fz[i];
    bwd(q->n, q->C, q->w);
    return check(q);
}

/* x = Gam w + xhat and the soft general rows' violations of g (finite rho1 = soft) */
__attribute__((noinline)) void pmpc_finish(pmpc_qp *q) {
    int64_t n = q->n, r = n + q->m;
    for (int64_t i = 0; i < q->nxs; ++i)
        q->x[i] = dot(q->glen[i], q->Gam + i * n, q->w) + q->xhat[i];
    for (int64_t t = 0; t < q->stages; ++t)
        for (int64_t j = 0; j < q->ng; ++j) {
            int64_t i = n + t * q->row + j;
            double v = 0.0;
            if (isfinite(q->rho1[i])) {
                double lo = q->b[r + i] - q->g[i], hi = q->g[i] - q->b[i];
                v = lo > hi ? lo : hi;
                if (!(v > 0.0)) v = 0.0;
            }
            q->slack[t * q->ng + j] = v;
        }
}

/* pmpc_factor, then pmpc_free and, if no row is violated, pmpc_finish: the solve of a QP
   whose guessed active set is empty in one call. -1 if H is not > 0, else the number of
   violated rows */
int64_t pmpc_factor_free(pmpc_qp *q) {
    if (pmpc_factor(q)) return -1;
    int64_t nv = pmpc_free(q);
    if (nv == 0) pmpc_finish(q);
    return nv;
}

/* y := C^-1 a_p for row p of [I; A] */
static void row(pmpc_qp *q, int64_t p, double *y) {
    int64_t n = q->n;
    if (p < n) {
        memset(y, 0, n * sizeof(double));
        y[p] = 1.0;
    } else {
        int64_t l = q->len[p - n];
        memcpy(y, q->A + (p - n) * n, l * sizeof(double));
        memset(y + l, 0, (n - l) * sizeof(double));
    }
    fwd(n, q->C, y);
}

/* The guessed active set P[:k] (sides and slack states from lp: > 0 upper bound, < 0
   lower, |lp| > rho1 the soft row's slack positive), corrected primal-dual active-set
   style at most max_solve - 1 times: rows of multiplier < 0 leave, soft rows whose
   multiplier crosses rho1 change state, violated rows join. 0 = the QP's solution (P[:k]
   sorted, lam, w, g), 1 = no KKT point within max_solve solves, 3 = singular, 4 = a row
   off its bound (inaccurate), 5 = more than n rows */
int64_t pmpc_guess(pmpc_qp *q) {
    int64_t n = q->n, k = q->k, r = n + q->m;
    int64_t *P = q->P;
    const double *fz = q->fz;
    double *Y = q->Y, *S = q->S, *lam = q->lam, *sg = q->sg;
    unsigned char *sl = q->sl, *mark = q->mark;
    for (int64_t a = 0; a < k; ++a) {
        sg[a] = q->lp[a] < 0.0 ? -1.0 : 1.0;
        sl[a] = fabs(q->lp[a]) > q->rho1[P[a]];
        row(q, P[a], Y + a * n);
    }
    for (int64_t it = 0; it < q->max_solve; ++it) {
        /* (Y Y^T + D) lam' = Y fz + beta', lam = -lam' (S lower, row-major) */
        for (int64_t a = 0; a < k; ++a) {
            const double *ya = Y + a * n;
            int64_t p = P[a];
            double d = sl[a] ? q->inv_rho2[p] : 0.0;
            for (int64_t c = 0; c < a; ++c) S[a * k + c] = dot(n, ya, Y + c * n);
            S[a * k + a] = dot(n, ya, ya) + d;
            lam[a] = dot(n, ya, fz) + q->b[p + (sg[a] < 0.0 ? r : 0)]
                     - (sl[a] ? sg[a] * d * q->rho1[p] : 0.0);
        }
        for (int64_t j = 0; j < k; ++j) {  /* Cholesky of S */
            double *sj = S + j * k, d = sj[j] - dot(j, sj, sj);
            if (!(d > 0.0)) return 3;
            d = sqrt(d);
            sj[j] = d;
            for (int64_t i = j + 1; i < k; ++i) {
                double *si = S + i * k;
                si[j] = (si[j] - dot(j, si, sj)) / d;
            }
        }
        for (int64_t i = 0; i < k; ++i)
            lam[i] = (lam[i] - dot(i, S + i * k, lam)) / S[i * k + i];
        for (int64_t i = k - 1; i >= 0; --i) {
            double v = lam[i];
            for (int64_t j = i + 1; j < k; ++j) v -= S[j * k + i] * lam[j];
            lam[i] = v / S[i * k + i];
        }
        /* dual side: leave, or change state */
        int64_t kk = 0, changed = 0;
        for (int64_t a = 0; a < k; ++a) {
            double l = -lam[a], mu = sg[a] * l, rho1 = q->rho1[P[a]];
            if (!(mu >= 0.0)) { changed = 1; continue; }
            if (!sl[a] && mu > rho1) { sl[a] = 1; changed = 1; }
            else if (sl[a] && mu < rho1) { sl[a] = 0; changed = 1; }
            if (kk != a) {
                P[kk] = P[a]; sg[kk] = sg[a]; sl[kk] = sl[a];
                memcpy(Y + kk * n, Y + a * n, n * sizeof(double));
            }
            lam[kk++] = l;
        }
        k = kk;
        if (changed) continue;
        /* primal side: w = C^-T (-fz - Y^T lam), every row */
        for (int64_t i = 0; i < n; ++i) q->w[i] = -fz[i];
        for (int64_t a = 0; a < k; ++a) {
            const double *ya = Y + a * n;
            double l = lam[a];
            for (int64_t i = 0; i < n; ++i) q->w[i] -= ya[i] * l;
        }
        bwd(n, q->C, q->w);
        int64_t nv = check(q), add = 0, bad = 0;
        for (int64_t a = 0; a < k; ++a) mark[P[a]] = 1 + sl[a];
        for (int64_t v = 0; v < nv; ++v) {
            int64_t p = q->viol[v];
            if (mark[p] == 2) continue;          /* a row with slack: violated by design */
            if (mark[p] == 1) { bad = 1; continue; }  /* a held row off its bound */
            if (k + add >= n) { bad = 2; break; }
            P[k + add] = p;
            sg[k + add] = q->g[p] > q->bt[p] ? 1.0 : -1.0;
            sl[k + add] = 0;
            row(q, p, Y + (k + add) * n);
            lam[k + add] = 0.0;
            ++add;
        }
        for (int64_t a = 0; a < k; ++a) mark[P[a]] = 0;
        if (bad) return bad == 1 ? 4 : 5;
        if (add) { k += add; continue; }
        /* the held rows at their bounds (with slack: beyond by sigma) */
        for (int64_t a = 0; a < k; ++a) {
            int64_t p = P[a];
            double target = q->b[p + (sg[a] < 0.0 ? r : 0)];
            if (sl[a]) target += sg[a] * (sg[a] * lam[a] - q->rho1[p]) * q->inv_rho2[p];
            if (!(fabs(q->g[p] - target) <= q->tolerance)) return 4;
        }
        for (int64_t a = 1; a < k; ++a) {  /* sort P (with lam) */
            int64_t p = P[a];
            double l = lam[a];
            int64_t c = a - 1;
            for (; c >= 0 && P[c] > p; --c) { P[c + 1] = P[c]; lam[c + 1] = lam[c]; }
            P[c + 1] = p;
            lam[c + 1] = l;
        }
        q->k = k;
        q->max_solve = it + 1;
        return 0;
    }
    return 1;
}
"""

_P = ctypes.c_void_p


class _Qp(ctypes.Structure):
    _fields_ = [("n", ctypes.c_int64), ("m", ctypes.c_int64), ("k", ctypes.c_int64),
                ("H", _P), ("C", _P), ("f", _P), ("fz", _P), ("A", _P), ("len", _P), ("b", _P),
                ("tol", _P), ("bt", _P), ("rho1", _P), ("inv_rho2", _P), ("P", _P), ("lp", _P),
                ("max_solve", ctypes.c_int64), ("tolerance", ctypes.c_double), ("Y", _P),
                ("S", _P), ("lam", _P), ("sg", _P), ("sl", _P), ("mark", _P),
                ("w", _P), ("g", _P), ("viol", _P), ("nviol", ctypes.c_int64),
                ("stages", ctypes.c_int64), ("row", ctypes.c_int64), ("ng", ctypes.c_int64),
                ("nxs", ctypes.c_int64), ("Gam", _P), ("glen", _P), ("xhat", _P), ("x", _P),
                ("slack", _P)]


_LIB: list = []  # [library or None] once tried


def load():
    """The compiled kernels (ctypes library), or None where code generation is unavailable."""
    if not _LIB:
        lib = compiled_c("pmpc_daqp_kernels", SOURCE)
        if lib is not None:
            for name in ("pmpc_factor", "pmpc_guess", "pmpc_free", "pmpc_finish",
                         "pmpc_factor_free"):
                fn = getattr(lib, name)
                fn.argtypes = [ctypes.POINTER(_Qp)]
                fn.restype = None if name == "pmpc_finish" else ctypes.c_int64
        _LIB.append(lib)
    return _LIB[0]


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


class Workspace:
    """The kernels' arguments for one condensed QP object, in persistent buffers.

    Parameters
    ----------
    lib : ctypes library from :func:`load`
    c : CondensedQp
        The QP whose arrays (``H``, ``f``, ``A``, ``row_len``, ``bounds``) the kernels
        read; it is refilled in place between calls.
    tol_rows : ndarray (2, n + m)
        Widening of the bounds in the row check (``+tol``, ``−tol``; ``±inf`` on rows
        that do not depend on ``w``).
    rho1, inv_rho2 : ndarray (n + m,)
        Largest multiplier of a row without slack (∞ on hard rows) and ``1/ρ2`` of its
        slack penalty (0 on hard rows).
    tol : float
        Tolerance of a guessed row's distance from its bound.
    g : ndarray (n + m,)
        Receives ``[w; A w]`` of the last check.

    Attributes
    ----------
    C : ndarray (n, n), Fortran order
        Lower Cholesky factor after :meth:`factor` (LAPACK layout; upper part unused).
    fz, bt, w, viol : ndarray
        ``C⁻¹ f``, the widened bounds, the last ``w`` and violated rows.
    """

    def __init__(self, lib, c, tol_rows: np.ndarray, rho1: np.ndarray, inv_rho2: np.ndarray,
                 tol: float, g: np.ndarray):
        n, r = c.n, c.n + c.m
        self.lib, self.n = lib, n
        self.C = np.zeros((n, n), order="F")
        self.fz, self.w = np.zeros(n), np.zeros(n)
        self.bt = np.empty((2, r))
        self.viol = np.zeros(r, dtype=np.int64)
        self.mark = np.zeros(r, dtype=np.uint8)
        self.P, self.lp = np.zeros(n, dtype=np.int64), np.zeros(n)  # at most n rows held
        self.Y, self.S = np.zeros((n, n)), np.zeros((n, n))
        self.lam, self.sg, self.sl = np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.uint8)
        d = c.dims
        self.x, self.slack = np.zeros((d.N + 1, d.nx)), np.zeros((d.N + 1, d.ng))
        self._keep = (c.H, c.f, c.A, c.row_len, c.bounds, c.Gam, c.gam_len, c.xhat, tol_rows,
                      rho1, inv_rho2, g)  # the struct points into these
        q = self.q = _Qp()
        q.n, q.m, q.k, q.tolerance = n, c.m, 0, tol
        q.stages, q.row, q.ng, q.nxs = d.N + 1, c.row, d.ng, (d.N + 1) * d.nx
        for name, arr in (("H", c.H), ("C", self.C), ("f", c.f), ("fz", self.fz), ("A", c.A),
                          ("len", c.row_len), ("b", c.bounds), ("tol", tol_rows),
                          ("bt", self.bt), ("rho1", rho1), ("inv_rho2", inv_rho2),
                          ("P", self.P), ("lp", self.lp), ("Y", self.Y), ("S", self.S),
                          ("lam", self.lam), ("sg", self.sg), ("sl", self.sl),
                          ("mark", self.mark), ("w", self.w), ("g", g), ("viol", self.viol),
                          ("Gam", c.Gam), ("glen", c.gam_len), ("xhat", c.xhat),
                          ("x", self.x), ("slack", self.slack)):
            assert arr.flags.c_contiguous or arr.flags.f_contiguous
            setattr(q, name, _ptr(arr))
        self._ref = ctypes.byref(q)

    def factor(self) -> bool:
        """``C``, ``fz`` and ``bt`` of the QP's current data; False if ``H`` is not ≻ 0."""
        return self.lib.pmpc_factor(self._ref) == 0

    def free(self) -> int:
        """The unconstrained minimiser into ``w``; the number of violated rows."""
        return self.lib.pmpc_free(self._ref)

    def factor_free(self) -> int:
        """:meth:`factor`, then :meth:`free` and, if it violates no row, the states and
        slacks of :meth:`finish` (read them with :meth:`solution`): the unconstrained
        minimiser's whole solve in one call. −1 if ``H`` is not ≻ 0, else the number of
        violated rows."""
        return self.lib.pmpc_factor_free(self._ref)

    def solution(self) -> tuple[np.ndarray, np.ndarray]:
        """The states and slacks of the last :meth:`finish` (or of a
        :meth:`factor_free` that found no violated row), new arrays."""
        return self.x.copy(), self.slack.copy()

    def finish(self) -> tuple[np.ndarray, np.ndarray]:
        """States ``Γ w + x̂`` (N+1, nx) and soft-row violations (N+1, ng) at ``w`` (the
        row values ``g`` must be those of ``w``), as :meth:`CondensedQp.states` and
        :meth:`CondensedQp.slack` give them; new arrays."""
        self.lib.pmpc_finish(self._ref)
        return self.x.copy(), self.slack.copy()

    def guess(self, P: np.ndarray, lp: np.ndarray, max_solve: int):
        """The QP's solution from the guessed active set ``P`` (sides and slack states from
        ``lp``; ``P.size ≤ n``), corrected at most ``max_solve − 1`` times: ``(w, active
        rows, their multipliers, solves used)`` (new arrays; ``g`` then holds ``[w; A w]``),
        or None."""
        k = P.size
        self.P[:k] = P
        self.lp[:k] = lp
        q = self.q
        q.k, q.max_solve = k, max_solve
        if self.lib.pmpc_guess(self._ref) != 0:
            return None
        k = q.k
        return self.w.copy(), self.P[:k].copy(), self.lam[:k].copy(), q.max_solve
