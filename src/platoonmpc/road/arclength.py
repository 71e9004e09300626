"""Fit a C² cubic spline through waypoints and re-parameterise it by arc length.

The fit runs once per path (when a road is loaded or a lane reference is built); the
result is an :class:`ArcSpline`, a cubic spline ``r(s)`` on uniformly spaced knots with
``|dr/ds| = 1`` to within ``speed_tol``, stored as tables for fast evaluation (the public
interface is :class:`platoonmpc.road.centerline.Centerline`).

Procedure
---------
1. Interpolate the waypoints with a :class:`scipy.interpolate.CubicSpline` on the
   chord-length parameter ``u`` (cumulative waypoint distance): *not-a-knot* ends for an
   open path, periodic for a closed one.
2. Compute its arc length ``S(u)`` segment by segment with Gauss–Legendre quadrature.
3. Resample it at equal arc length (``u(s)`` by Newton on ``S(u) = s``), refit a cubic
   spline on ``s`` (clamped to the unit end tangents when open, periodic when closed).
4. Check ``max | |dr/ds| − 1 |`` on interior points of every knot interval; if it is not
   below ``speed_tol``, halve the knot spacing and resample again.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import CubicSpline

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_MAX_REFINE = 6


class ArcSpline:
    """Arc-length cubic spline with tables for fast evaluation.

    Holds, per knot interval ``j`` (uniform spacing ``h``), the cubic coefficients of
    ``x(s)``, ``y(s)`` and of the unwrapped heading ``Φ(s)`` (a cubic Hermite interpolant
    of the spline's knot headings and curvatures), arranged so that one Horner pass over
    the local coordinate ``u = s − s_j`` returns ``r, Φ``, their first and second
    derivatives at once (:meth:`eval`).

    Parameters
    ----------
    breaks : ndarray, shape (m + 1,)
        Uniform knots ``s_j = j h`` [m].
    coeffs : ndarray, shape (4, m, 2)
        Power-basis coefficients of ``r(s)`` per interval, highest power first (the
        :class:`scipy.interpolate.PPoly` layout).
    closed : bool
        Whether the path is periodic.
    waypoint_s : ndarray, shape (k,)
        Arc length [m] of each input waypoint along the fitted path.
    speed_error : float
        Measured ``max | |dr/ds| − 1 |`` (dimensionless).
    """

    def __init__(self, breaks, coeffs, closed, waypoint_s, speed_error):
        self.breaks = breaks
        self.length = float(breaks[-1])
        self.closed = bool(closed)
        self.waypoint_s = waypoint_s
        self.speed_error = float(speed_error)
        self.m = len(breaks) - 1
        self.h = self.length / self.m
        self._tables(coeffs)

    def _tables(self, coeffs: np.ndarray) -> None:
        a, b, c, d = coeffs
        h = self.h
        end_p = ((a[-1] * h + b[-1]) * h + c[-1]) * h + d[-1]
        end_d1 = (3 * a[-1] * h + 2 * b[-1]) * h + c[-1]
        end_d2 = 6 * a[-1] * h + 2 * b[-1]
        self.knot_xy = np.vstack([d, end_p])
        d1 = np.vstack([c, end_d1])
        d2 = np.vstack([2 * b, end_d2])
        head = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
        kap = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.hypot(d1[:, 0], d1[:, 1]) ** 3
        self.turn = float(head[-1] - head[0]) if self.closed else 0.0
        # Hermite cubic of the heading on each interval: value and slope match at knots.
        dh = np.diff(head) / h
        ha = (kap[:-1] + kap[1:] - 2 * dh) / h**2
        hb = (3 * dh - 2 * kap[:-1] - kap[1:]) / h
        A = np.column_stack([a, ha])           # (m, 3): columns x, y, Φ
        B = np.column_stack([b, hb])
        Cc = np.column_stack([c, kap[:-1]])
        D = np.column_stack([d, head[:-1]])
        zero = np.zeros_like(A)
        # Stacked Horner: ((T3 u + T2) u + T1) u + T0 gives rows [f, f', f''] (9 each);
        # the four blocks sit in one row-major (36, m) table so that a single gather
        # serves an evaluation and every evaluated quantity is a contiguous row.
        self._T = np.ascontiguousarray(np.vstack([
            np.hstack([A, zero, zero]).T, np.hstack([B, 3 * A, zero]).T,
            np.hstack([Cc, 2 * B, 6 * A]).T, np.hstack([D, Cc, 2 * B]).T,
        ]))
        self._cols = self._T.T.tolist()  # per-interval columns as floats, for eval_point
        self.rows_table = np.ascontiguousarray(self._T.T)  # (m, 36): one row per interval

    def reduce(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Clamp (open) or wrap (closed) flat ``s`` [m]; return it and the lap count."""
        if self.closed:
            lap = np.floor(s * (1.0 / self.length))
            return s - lap * self.length, lap
        return np.minimum(np.maximum(s, 0.0), self.length), None

    def reduce_point(self, s: float) -> tuple[float, float | None]:
        """:meth:`reduce` of one ``s`` [m] in float arithmetic (same rounding)."""
        if self.closed:
            lap = math.floor(s * (1.0 / self.length))
            return s - lap * self.length, float(lap)
        return min(max(s, 0.0), self.length), None

    def eval_point(self, s: float) -> list[float]:
        """:meth:`eval` at one reduced ``s`` in float arithmetic (same operations, same
        rounding); for single points, where NumPy's per-call overhead would dominate."""
        i = min(int(s * (1.0 / self.h)), self.m - 1)
        u = s - i * self.h
        k = self._cols[i]
        return [((k[r] * u + k[9 + r]) * u + k[18 + r]) * u + k[27 + r] for r in range(9)]

    def eval_point_rows(self, s: float, rows: tuple[int, ...]) -> list[float]:
        """Only the ``rows`` of :meth:`eval_point` at one reduced ``s`` (same operations,
        same rounding: each row is its own Horner polynomial)."""
        i = min(int(s * (1.0 / self.h)), self.m - 1)
        u = s - i * self.h
        k = self._cols[i]
        return [((k[r] * u + k[9 + r]) * u + k[18 + r]) * u + k[27 + r] for r in rows]

    def eval_point_row(self, s: float, r: int) -> float:
        """Row ``r`` of :meth:`eval_point` at one reduced ``s`` (same operations)."""
        i = min(int(s * (1.0 / self.h)), self.m - 1)
        u = s - i * self.h
        k = self._cols[i]
        return ((k[r] * u + k[9 + r]) * u + k[18 + r]) * u + k[27 + r]

    def eval(self, s: np.ndarray) -> np.ndarray:
        """Rows ``[x, y, Φ, x', y', Φ', x'', y'', Φ'']`` (9, n) at reduced flat ``s``.

        ``Φ`` and its derivatives come from the heading interpolant; use ``x', y', x'',
        y''`` for the exact spline tangent and curvature.
        """
        i = np.minimum(s * (1.0 / self.h), self.m - 1).astype(np.intp)
        u = s - i * self.h
        k = self._T.take(i, axis=1)
        out = k[0:9] * u
        out += k[9:18]
        out *= u
        out += k[18:27]
        out *= u
        out += k[27:36]
        return out


def chord_spline(xy: np.ndarray, closed: bool) -> CubicSpline:
    """Cubic spline through ``xy`` (k, 2) [m] on the chord-length parameter [m]."""
    pts = np.vstack([xy, xy[:1]]) if closed else xy
    u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    return CubicSpline(u, pts, bc_type="periodic" if closed else "not-a-knot")


def _gauss_length(spl: CubicSpline, u0: np.ndarray, u1: np.ndarray) -> np.ndarray:
    """Arc length [m] of ``spl`` from ``u0`` to ``u1`` (8-node Gauss–Legendre)."""
    half = 0.5 * (u1 - u0)
    nodes = (0.5 * (u0 + u1))[:, None] + half[:, None] * _GL_X[None, :]
    speed = np.linalg.norm(spl(nodes, 1), axis=-1)
    return half * (speed @ _GL_W)


def _invert_arclength(spl: CubicSpline, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Parameter ``u`` with ``S(u) = s`` (Newton from a linear guess, 4 iterations)."""
    seg = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2)
    lo, hi = spl.x[seg], spl.x[seg + 1]
    u = lo + (s - cum[seg]) / (cum[seg + 1] - cum[seg]) * (hi - lo)
    for _ in range(4):
        resid = cum[seg] + _gauss_length(spl, lo, u) - s
        u = np.clip(u - resid / np.linalg.norm(spl(u, 1), axis=-1), lo, hi)
    return u


def _speed_error(spl: CubicSpline) -> float:
    """``max | |dr/ds| − 1 |`` at the knots and at 4 interior points per interval."""
    frac = np.array([0.0, 0.2, 0.4, 0.6, 0.8])
    s = (spl.x[:-1, None] + np.diff(spl.x)[:, None] * frac[None, :]).ravel()
    s = np.append(s, spl.x[-1])
    return float(np.max(np.abs(np.linalg.norm(spl(s, 1), axis=-1) - 1.0)))


def fit_arclength(
    xy: np.ndarray, *, closed: bool, spacing: float = 1.0, speed_tol: float = 1e-5
) -> ArcSpline:
    """Fit an arc-length cubic spline through waypoints.

    Parameters
    ----------
    xy : array_like, shape (k, 2)
        Waypoints [m], distinct consecutive points, k ≥ 4 (validated by the caller).
    closed : bool
        Close the path from the last waypoint back to the first (periodic spline).
    spacing : float
        Initial knot spacing of the arc-length spline [m]; halved until the speed
        tolerance holds.
    speed_tol : float
        Required ``max | |dr/ds| − 1 |``.

    Returns
    -------
    ArcSpline

    Raises
    ------
    ValueError
        If the tolerance cannot be met (degenerate waypoints, e.g. a cusp).
    """
    xy = np.asarray(xy, dtype=float)
    base = chord_spline(xy, closed)
    cum = np.concatenate([[0.0], np.cumsum(_gauss_length(base, base.x[:-1], base.x[1:]))])
    length = float(cum[-1])
    for _ in range(_MAX_REFINE):
        m = max(int(np.ceil(length / spacing)), 8)
        s = np.linspace(0.0, length, m + 1)
        pts = base(_invert_arclength(base, cum, s))
        if closed:
            pts[-1] = pts[0]
            bc = "periodic"
        else:
            t0, t1 = base(base.x[[0, -1]], 1)
            bc = ((1, t0 / np.linalg.norm(t0)), (1, t1 / np.linalg.norm(t1)))
        spl = CubicSpline(s, pts, bc_type=bc)
        err = _speed_error(spl)
        if err < speed_tol:
            return ArcSpline(s, spl.c, closed, cum[: len(xy)].copy(), err)
        spacing /= 2.0
    raise ValueError(f"arc-length fit did not reach |dp/ds| - 1 < {speed_tol} (got {err:.2e})")
