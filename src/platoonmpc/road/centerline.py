"""Arc-length parameterised planar path with a corridor: the geometry of MPCC.

:class:`Centerline` is the path ``r(s)`` that the contouring controller tracks (paper
Section III-A: contouring error ``e_c``, lag error ``e_l``, path heading ``Φ(s)``,
curvature ``κ(s)`` used in eq. (13) and in the friction-circle constraint) together with
the corridor whose border points ``p_L``, ``p_R`` feed the lane-keeping slab constraints
of Section III-B 2).

Conventions: ``s`` [m] is the arc length from the first waypoint; the normal ``n`` is the
*left* normal (``t`` rotated by +90°), so ``e_c > 0`` left of the path and ``κ > 0`` in a
left turn; ``e_l > 0`` ahead of ``r(s)``. On an open path ``s`` is clamped to
``[0, L]``; on a closed one it wraps, and the heading keeps counting turns so that it is
continuous in ``s`` across laps.

Every method is vectorised: ``s`` of any shape gives outputs of shape ``s.shape`` (scalars)
or ``s.shape + (2,)`` (points and vectors). Evaluation indexes the uniform knots directly
and runs Horner's scheme on the stored spline coefficients, so one controller step
(21 stages) costs a few tens of microseconds.
"""

from __future__ import annotations

import math
import threading
from typing import Callable, NamedTuple, Union

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from ..codegen import compiled
from . import _native
from .arclength import fit_arclength

Width = Union[float, Callable[[np.ndarray], np.ndarray]]
"""A corridor half-width [m]: a constant or a vectorised function of ``s`` [m]."""


class PathFrame(NamedTuple):
    """Everything a controller stage needs about the path at progress ``s``.

    Attributes
    ----------
    s : ndarray
        Progress [m] at which the frame is evaluated (clamped to [0, L] if open).
    xy, tangent, normal : ndarray, shape (..., 2)
        Path point r(s) [m], unit tangent t(s), unit left normal n(s).
    heading : ndarray
        Path heading Φ(s) [rad], continuous (unwrapped) in s.
    kappa : ndarray
        Signed curvature κ(s) [1/m], left turn positive.
    p_left, p_right : ndarray, shape (..., 2)
        Corridor border points p_L, p_R [m] of Section III-B 2).
    """

    s: np.ndarray
    xy: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    heading: np.ndarray
    kappa: np.ndarray
    p_left: np.ndarray
    p_right: np.ndarray

    def columns(self) -> np.ndarray:
        """``s, x, y, Φ, κ, p_L (2), p_R (2)`` of a 1-D frame as the columns of one (n, 9)
        array: a view of the frame's table where the frame is one (:meth:`Centerline.frame`
        evaluated in compiled code), else a new array."""
        return np.column_stack([self.s, self.xy, self.heading, self.kappa, self.p_left,
                                self.p_right])


class _TableFrame(PathFrame):
    """A :class:`PathFrame` whose fields are the columns of one frame table (n, 13)
    ``table`` (:func:`_as_frame`): :meth:`columns` is a view of it."""

    def columns(self) -> np.ndarray:
        return self.table[:, :9]

    @classmethod
    def _make(cls, iterable) -> PathFrame:  # (``_replace``: fields that are not the table's)
        return PathFrame._make(iterable)


class Frenet(NamedTuple):
    """Frenet coordinates of a point: progress ``s`` [m], contouring ``e_c`` [m, left
    positive] and lag ``e_l`` [m, ahead positive; ≈ 0 except beyond an open end]."""

    s: np.ndarray
    e_c: np.ndarray
    e_l: np.ndarray


class Centerline:
    """C² planar path r(s), parameterised by arc length, with a corridor.

    Parameters
    ----------
    waypoints : array_like, shape (k, 2)
        Path points [m], k ≥ 4, no two consecutive points equal. A closed path must not
        repeat its first point at the end.
    closed : bool
        Whether the path returns from the last waypoint to the first.
    left_width, right_width : float or callable
        Corridor extent [m] left and right of the path, constant or a vectorised
        function of s [m].
    spacing : float
        Knot spacing [m] of the arc-length spline (refined automatically until
        ``| |dp/ds| − 1 | < 1e-5``).

    Notes
    -----
    The waypoints are interpolated by a cubic spline on the chord-length parameter
    (*not-a-knot* ends, or periodic when closed), which is then re-parameterised by arc
    length; see :mod:`platoonmpc.road.arclength`.
    """

    def __init__(
        self,
        waypoints: ArrayLike,
        *,
        closed: bool = False,
        left_width: Width = 0.0,
        right_width: Width = 0.0,
        spacing: float = 1.0,
    ) -> None:
        xy = np.array(waypoints, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 4:
            raise ValueError(f"waypoints must have shape (k >= 4, 2), got {xy.shape}")
        if np.any(np.linalg.norm(np.diff(xy, axis=0), axis=1) == 0.0):
            raise ValueError("consecutive waypoints must be distinct")
        xy.setflags(write=False)
        self._waypoints = xy
        self._fit = fit_arclength(xy, closed=closed, spacing=spacing)
        self._tree = cKDTree(self._fit.knot_xy)
        self._wl, self._wr = left_width, right_width
        self._frame_bufs = threading.local()  # per thread: {n: _FrameFn} (frame())

    def with_corridor(self, left_width: Width, right_width: Width) -> "Centerline":
        """The same path with another corridor [m] (shares the fitted spline)."""
        new = object.__new__(Centerline)
        new.__dict__.update(self.__dict__)
        new._wl, new._wr = left_width, right_width
        new._frame_bufs = threading.local()
        return new

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_frame_bufs"]  # buffers of this process's threads
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._frame_bufs = threading.local()

    # ------------------------------------------------------------------ properties
    @property
    def length(self) -> float:
        """Arc length L [m]."""
        return self._fit.length

    @property
    def closed(self) -> bool:
        """Whether the path is closed (s wraps modulo L)."""
        return self._fit.closed

    @property
    def waypoints(self) -> np.ndarray:
        """Input waypoints (k, 2) [m], read-only."""
        return self._waypoints

    @property
    def waypoint_s(self) -> np.ndarray:
        """Arc length [m] of each input waypoint along the path."""
        return self._fit.waypoint_s.copy()

    @property
    def speed_error(self) -> float:
        """Measured ``max | |dp/ds| − 1 |`` of the arc-length fit."""
        return self._fit.speed_error

    @property
    def knots(self) -> np.ndarray:
        """Uniform spline knots [m] (a convenient dense sampling of s)."""
        return self._fit.breaks.copy()

    def __repr__(self) -> str:
        kind = "closed" if self.closed else "open"
        return f"Centerline({kind}, length={self.length:.1f} m, knots={self._fit.m + 1})"

    # ------------------------------------------------------------------ evaluation
    def _rows(self, s: ArrayLike):
        """Table rows (9, n) at ``s``, the reduced flat s, the lap count, the s shape."""
        s = np.asarray(s, dtype=float)
        if s.size == 1:  # one point: float arithmetic, identical to the vector path
            red, lap = self._fit.reduce_point(float(s.flat[0]))
            return (np.array(self._fit.eval_point(red))[:, None], np.array([red]),
                    None if lap is None else np.array([lap]), s.shape)
        red, lap = self._fit.reduce(s.reshape(-1))
        return self._fit.eval(red), red, lap, s.shape

    def position(self, s: ArrayLike) -> np.ndarray:
        """Path point r(s) [m], shape ``s.shape + (2,)``."""
        out, _, _, shape = self._rows(s)
        return out[0:2].T.reshape(shape + (2,))

    def tangent(self, s: ArrayLike) -> np.ndarray:
        """Unit tangent t(s), shape ``s.shape + (2,)``."""
        out, _, _, shape = self._rows(s)
        return (out[3:5] / np.hypot(out[3], out[4])).T.reshape(shape + (2,))

    def normal(self, s: ArrayLike) -> np.ndarray:
        """Unit left normal n(s) (t rotated by +90°), shape ``s.shape + (2,)``."""
        return self.tangent(s) @ _ROT90

    def heading(self, s: ArrayLike) -> np.ndarray:
        """Path heading Φ(s) [rad], continuous in s (also across laps if closed)."""
        out, _, lap, shape = self._rows(s)
        head = out[2] if lap is None else out[2] + lap * self._fit.turn
        return head.reshape(shape)

    def curvature(self, s: ArrayLike) -> np.ndarray:
        """Signed curvature κ(s) = dΦ/ds [1/m], left turn positive."""
        out, _, _, shape = self._rows(s)
        return _kappa(out).reshape(shape)

    def widths(self, s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Corridor extents (left, right) [m] at s, each of shape ``s.shape``."""
        s = np.asarray(s, dtype=float)
        red = self._fit.reduce(s.reshape(-1))[0]
        return self._width(self._wl, red).reshape(s.shape), \
            self._width(self._wr, red).reshape(s.shape)

    @staticmethod
    def _width(w: Width, s: np.ndarray) -> np.ndarray:
        return np.broadcast_to(w(s) if callable(w) else np.float64(w), s.shape).copy()

    def borders(self, s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Corridor border points ``(p_L, p_R)`` [m] at s (Section III-B 2)."""
        f = self.frame(s)
        return f.p_left, f.p_right

    def frame(self, s: ArrayLike) -> PathFrame:
        """All path quantities at progress s in one evaluation (see :class:`PathFrame`).

        For a 1-D ``s`` of a size registered with :func:`register_frame_size` (the
        controller's N+1) the evaluation runs in one compiled call, same operations.
        """
        s = np.asarray(s, dtype=float)
        if s.ndim == 1 and s.size in _FRAME_FNS:
            return _as_frame(self._frame_compiled(s))
        out, red, lap, shape = self._rows(s)
        sp = np.hypot(out[3], out[4])
        t = out[3:5] / sp
        n = _ROT90.T @ t
        kappa = (out[3] * out[7] - out[4] * out[6]) / (sp * sp * sp)
        if lap is None:
            s_eval, heading = red, out[2]
        else:
            s_eval, heading = red + lap * self._fit.length, out[2] + lap * self._fit.turn
        wl, wr = self._wl, self._wr
        wl = wl(red) if callable(wl) else wl
        wr = wr(red) if callable(wr) else wr
        p = out[0:2]
        v = shape + (2,)
        return PathFrame(
            s_eval.reshape(shape), p.T.reshape(v), t.T.reshape(v), n.T.reshape(v),
            heading.reshape(shape), kappa.reshape(shape),
            (p + wl * n).T.reshape(v), (p - wr * n).T.reshape(v),
        )

    def _frame_table(self, s: np.ndarray) -> np.ndarray:
        """:meth:`frame` at a flat ``s`` as one table (n, 13), the columns of
        :func:`_frame_function` (its compiled call for a registered size)."""
        if s.size in _FRAME_FNS:
            return self._frame_compiled(s)
        f = self.frame(s)
        return np.column_stack([f.s, f.xy, f.heading, f.kappa, f.p_left, f.p_right,
                                f.tangent, f.normal])

    def _kernels(self, n: int):
        """This road's native kernels for ``n`` points in this thread
        (:mod:`platoonmpc.road._native`), or None (a size not registered with
        :func:`register_frame_size`, a corridor width that is a function, no compiler)."""
        bufs = self._frame_bufs
        try:
            return bufs.kernels[n]
        except AttributeError:
            bufs.kernels = {}
        except KeyError:
            pass
        k = None
        if n in _FRAME_FNS and not callable(self._wl) and not callable(self._wr):
            lib = _native.load(n, _frame_point().map(n))
            if lib is not None:
                k = _native.RoadKernels(lib, self._fit, n, self._wl, self._wr)
        bufs.kernels[n] = k
        return k

    def _frame_compiled(self, s: np.ndarray) -> np.ndarray:
        kern = self._kernels(s.size)
        if kern is not None:  # one native call; None: a NaN, which the path below handles
            out = kern.frame_table(s)
            if out is not None:
                return out
        fit, n = self._fit, s.size
        try:
            fn = self._frame_bufs.fns[n]
        except AttributeError:
            self._frame_bufs.fns = {}
            fn = self._frame_bufs.fns[n] = _FrameFn(_FRAME_FNS[n], n)
        except KeyError:
            fn = self._frame_bufs.fns[n] = _FrameFn(_FRAME_FNS[n], n)
        e = fn.extra
        wl, wr = self._wl, self._wr
        if fit.closed:
            red, lap = fit.reduce(s)
            e[:, 1], e[:, 2] = red + lap * fit.length, lap * fit.turn
        else:  # red = fit.reduce(s), straight into its column; no lap: no offsets
            red = e[:, 1]
            np.minimum(np.maximum(s, 0.0), fit.length, out=red)
            if not fn.filled:
                e[:, 2] = 0.0
        i = np.minimum(red * (1.0 / fit.h), fit.m - 1).astype(np.intp)
        fit.rows_table.take(i, axis=0, out=fn.coeffs)
        np.subtract(red, i * fit.h, out=e[:, 0])
        if callable(wl) or not fn.filled:
            e[:, 3] = wl(red) if callable(wl) else wl
        if callable(wr) or not fn.filled:
            e[:, 4] = wr(red) if callable(wr) else wr
        fn.filled = True  # the constant columns of this road's buffers are in place
        return fn()

    # ------------------------------------------------------------------ MPCC errors
    def _errors_flat(self, xy: ArrayLike, s: ArrayLike):
        out, _, _, shape = self._rows(s)
        pts = np.broadcast_to(np.asarray(xy, dtype=float), shape + (2,)).reshape(-1, 2).T
        sp = np.hypot(out[3], out[4])
        t = out[3:5] / sp
        dx, dy = pts[0] - out[0], pts[1] - out[1]
        e_c = t[0] * dy - t[1] * dx
        e_l = t[0] * dx + t[1] * dy
        return e_c, e_l, t, _kappa(out), shape

    def errors(self, xy: ArrayLike, s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """MPCC contouring and lag errors of point(s) ``xy`` at progress ``s``.

        ``e_c = n(s)·(p − r(s))`` (left positive), ``e_l = t(s)·(p − r(s))`` (ahead
        positive), in m; ``s`` need not be the projection of ``xy`` (Section III-A).

        Parameters
        ----------
        xy : array_like, shape ``s.shape + (2,)`` (or broadcastable)
            Planar positions [m].
        s : array_like
            Progress values [m].

        Returns
        -------
        e_c, e_l : ndarray, shape ``s.shape``
        """
        e_c, e_l, _, _, shape = self._errors_flat(xy, s)
        return e_c.reshape(shape), e_l.reshape(shape)

    def error_jacobian(self, xy: ArrayLike, s: ArrayLike) -> np.ndarray:
        """Closed-form Jacobian of ``(e_c, e_l)`` w.r.t. ``(X, Y, s)``.

        ``∂e_c/∂p = n``, ``∂e_l/∂p = t``, ``∂e_c/∂s = −κ e_l``, ``∂e_l/∂s = −1 + κ e_c``
        — the linearisation ``G_t`` of the MPCC error map in Section III-A.

        Returns
        -------
        ndarray, shape ``s.shape + (2, 3)``
            Rows ``(e_c, e_l)``, columns ``(X, Y, s)`` (dimensionless).
        """
        e_c, e_l, t, kappa, shape = self._errors_flat(xy, s)
        jac = np.empty((len(e_c), 2, 3))
        jac[:, 0, 0], jac[:, 0, 1] = -t[1], t[0]
        jac[:, 1, :2] = t.T
        jac[:, 0, 2] = -kappa * e_l
        jac[:, 1, 2] = kappa * e_c - 1.0
        return jac.reshape(shape + (2, 3))

    # ------------------------------------------------------------------ projection
    def project(
        self, xy: ArrayLike, s_guess: ArrayLike | None = None, *, max_iter: int = 12,
        tol: float = 1e-4, max_step: float = 10.0,
    ) -> Frenet:
        """Orthogonal projection of point(s) onto the path.

        Newton iterations on ``t(s)·(p − r(s)) = 0`` (i.e. on the squared distance, with
        the second-order term kept positive and steps clamped to ``max_step``), started
        from ``s_guess`` or, without a guess or if the warm start fails to converge, from
        the nearest knot (a k-d tree over a ~1 m table: global search).

        Parameters
        ----------
        xy : array_like, shape (..., 2)
            Planar points [m].
        s_guess : array_like, shape (...), optional
            Warm start [m], e.g. the previous projection of the same vehicle.
        max_iter : int
            Newton iterations per start.
        tol : float
            Newton step [m] below which the iteration stops; the final step is applied
            to first order, leaving an error of order κ·tol² (≪ 1e-9 m by default).
        max_step : float
            Largest Newton step [m]; keep it well below the smallest radius.

        Returns
        -------
        Frenet
            ``s`` clamped to [0, L] (open; beyond an end ``e_l`` carries the remaining
            offset) or wrapped into [0, L) (closed), with ``e_c``, ``e_l`` at that s.
        """
        pts = np.asarray(xy, dtype=float)
        shape = pts.shape[:-1]
        pts = pts.reshape(-1, 2).T
        if s_guess is None:
            s0 = self._global_guess(pts)
        else:
            s0 = np.broadcast_to(np.asarray(s_guess, dtype=float), shape).reshape(-1)
        if s0.size == 1:  # one warm-started point (a controller step): float arithmetic
            s, e_c, e_l, ok = (np.array([v]) for v in self._newton_point(
                float(pts[0, 0]), float(pts[1, 0]), float(s0[0]), max_iter, tol, max_step))
        else:
            s, e_c, e_l, ok = self._newton(pts, s0, max_iter, tol, max_step)
        if s_guess is not None and not ok.all():
            bad = ~ok
            s[bad], e_c[bad], e_l[bad], _ = self._newton(
                pts[:, bad], self._global_guess(pts[:, bad]), max_iter, tol, max_step)
        if self._fit.closed:
            s = s % self._fit.length
            s[s >= self._fit.length] = 0.0   # -1e-17 % L rounds to L
        return Frenet(s.reshape(shape), e_c.reshape(shape), e_l.reshape(shape))

    def project_near(self, xy: ArrayLike, s_guess: ArrayLike, *, max_iter: int = 8,
                     tol: float = 0.02, max_step: float = 10.0, frame: bool = True
                     ) -> tuple[Frenet, PathFrame | None]:
        """:meth:`project` of points near a good guess, with the path frame there.

        Newton on ``t(s)·(p − r(s)) = 0`` (the same fixed point as :meth:`project`) with
        each iterate's :meth:`frame` — one compiled call for a registered size, as a
        received plan of N+1 nodes is — instead of the spline table: a receiver
        reconstructing a neighbour's plan needs the frame at the projection anyway.
        The last step (below ``tol`` [m]) is applied to first order, which leaves an
        error of about κ·tol²/2 in s (≤ 1e-6 m for tol = 2 cm on a 200 m radius).
        Points that do not converge from their guess are projected by :meth:`project`.

        Returns
        -------
        Frenet
            As :meth:`project` (``s`` wrapped into [0, L) on a closed path).
        PathFrame or None
            The frame at the last iterate, within ``tol`` of ``s``; None unless ``frame``
            (a receiver of a plan without covariances needs none).
        """
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        s = np.array(s_guess, dtype=float).reshape(-1)
        fit = self._fit
        kern = self._kernels(s.size) if s.size == pts.shape[0] else None
        if kern is not None:  # the iterations below in one native call (same numbers)
            got = kern.project_near(pts, s, max_iter, tol, max_step, frame)
            if got is not None:  # else a point did not converge: the path below decides
                s, e_c, e_l, table = got
                if fit.closed:
                    s = s % fit.length
                    s[s >= fit.length] = 0.0
                return Frenet(s, e_c, e_l), _as_frame(table) if frame else None
        for _ in range(max_iter):
            fr = self._frame_table(s)  # columns [s, x, y, Φ, κ, p_L, p_R, t, n]
            d = pts - fr[:, 1:3]
            dx, dy, kappa = d[:, 0], d[:, 1], fr[:, 4]
            e_l = fr[:, 9] * dx + fr[:, 10] * dy
            e_c = fr[:, 11] * dx + fr[:, 12] * dy
            # keep the curvature term from making the Hessian vanish (1 − κ e_c → 0)
            step = e_l / np.maximum(1.0 - kappa * e_c, 0.2)
            big = np.abs(step).max()
            if big > max_step:
                step = np.clip(step, -max_step, max_step)
            s_new = s + step
            if not fit.closed and (s_new.min() < 0.0 or s_new.max() > fit.length):
                s_new = np.clip(s_new, 0.0, fit.length)
            if big < tol:
                break
            s_prev, s = s, s_new
        else:  # not every point converged: the last step was applied, s is the frame's
            s = s_prev
        moved = s_new - s  # applied to first order below
        ok = np.abs(moved) < tol
        e_c, e_l = e_c - kappa * e_l * moved, e_l + (kappa * e_c - 1.0) * moved
        s = s_new
        at = _as_frame(fr) if frame else None
        if not ok.all():
            bad = ~ok
            far = self.project(pts[bad])
            s[bad], e_c[bad], e_l[bad] = far.s, far.e_c, far.e_l
            at = self.frame(s) if frame else None
        if fit.closed:
            s = s % fit.length
            s[s >= fit.length] = 0.0
        return Frenet(s, e_c, e_l), at

    def project_point(self, x: float, y: float, s_guess: float, *, max_iter: int = 12,
                      tol: float = 1e-4, max_step: float = 10.0) -> tuple[float, float, float]:
        """:meth:`project` of one point [m] warm-started at ``s_guess`` [m], in floats.

        The controller's per-step call: the same Newton iteration (same operations and
        rounding) without NumPy's per-call overhead; falls back to :meth:`project` (global
        search) if the warm start does not converge. Returns ``(s, e_c, e_l)`` [m].
        """
        x, y, s_guess = float(x), float(y), float(s_guess)
        got = None
        if _FRAME_FNS:  # the iterations in one native call (same operations)
            kern = self._kernels(next(iter(_FRAME_FNS)))
            if kern is not None:
                got = kern.project_point(x, y, s_guess, max_iter, tol, max_step)
        s, e_c, e_l, ok = got if got is not None else \
            self._newton_point(x, y, s_guess, max_iter, tol, max_step)
        if not ok:
            fr = self.project(np.array([[x, y]]), np.array([s_guess]), max_iter=max_iter,
                              tol=tol, max_step=max_step)
            return float(fr.s[0]), float(fr.e_c[0]), float(fr.e_l[0])
        if self._fit.closed:
            s = s % self._fit.length
            if s >= self._fit.length:  # -1e-17 % L rounds to L
                s = 0.0
        return s, e_c, e_l

    def project_point_heading(self, x: float, y: float, s_guess: float, *,
                              max_iter: int = 12, tol: float = 1e-4, max_step: float = 10.0
                              ) -> tuple[float, float, float, float]:
        """:meth:`project_point` and the :meth:`heading_point` [rad] at its ``s``:
        ``(s, e_c, e_l, Φ(s))``, in one native call where compiled (an open path; the same
        kernels, so the same numbers)."""
        x, y, s_guess = float(x), float(y), float(s_guess)
        if _FRAME_FNS and not self._fit.closed:  # (closed: s is wrapped in between)
            kern = self._kernels(next(iter(_FRAME_FNS)))
            if kern is not None:
                got = kern.project_point_heading(x, y, s_guess, max_iter, tol, max_step)
                if got is not None and got[3] and got[4] is not None:
                    return got[0], got[1], got[2], got[4]
        s, e_c, e_l = self.project_point(x, y, s_guess, max_iter=max_iter, tol=tol,
                                         max_step=max_step)
        return s, e_c, e_l, self.heading_point(s)

    def heading_point(self, s: float) -> float:
        """:meth:`heading` [rad] at one progress ``s`` [m], in floats (in one native call
        where compiled: the same operations)."""
        s = float(s)
        if _FRAME_FNS:
            kern = self._kernels(next(iter(_FRAME_FNS)))
            if kern is not None:
                head = kern.heading_point(s)
                if head is not None:  # None: an index Python's path rejects (it raises)
                    return head
        fit = self._fit
        red, lap = fit.reduce_point(s)
        head = fit.eval_point_row(red, _HEADING_ROW)
        return head if lap is None else head + lap * fit.turn

    def _global_guess(self, pts: np.ndarray) -> np.ndarray:
        _, idx = self._tree.query(pts.T)
        return idx * self._fit.h

    def _newton(self, pts, s, max_iter, tol, max_step):
        """Newton on the squared distance from points (2, n) [m], starting at s [m].

        Stops once every step is below ``tol``; that last step is applied with a
        first-order update of the errors (the closed-form Jacobian), which leaves an
        error of order κ·tol² in s. Returns s, e_c, e_l and the converged mask.
        """
        fit = self._fit
        for _ in range(max_iter):
            red = fit.reduce(s)[0]
            out = fit.eval(red)
            dx, dy = pts[0] - out[0], pts[1] - out[1]
            g = out[3] * dx + out[4] * dy
            sp2 = out[3] * out[3] + out[4] * out[4]
            # Keep the curvature term from making the Hessian vanish (1 − κ e_c → 0).
            hess = np.maximum(sp2 - out[6] * dx - out[7] * dy, 0.2 * sp2)
            step = np.minimum(np.maximum(g / hess, -max_step), max_step)
            s = red + step
            if not fit.closed:
                s = np.minimum(np.maximum(s, 0.0), fit.length)
            moved = s - red
            ok = np.abs(moved) < tol
            if ok.all():
                break
        sp = np.sqrt(sp2)
        e_c = (out[3] * dy - out[4] * dx) / sp
        e_l = g / sp
        kappa = (out[3] * out[7] - out[4] * out[6]) / (sp2 * sp)
        return s, e_c - kappa * e_l * moved, e_l + (kappa * e_c - 1.0) * moved, ok


    def _newton_point(self, x, y, s, max_iter, tol, max_step):
        """:meth:`_newton` for one point, in float arithmetic (same operations)."""
        fit = self._fit
        for _ in range(max_iter):
            red = fit.reduce_point(s)[0]
            px, py, d1x, d1y, d2x, d2y = fit.eval_point_rows(red, _XY_ROWS)
            dx, dy = x - px, y - py
            g = d1x * dx + d1y * dy
            sp2 = d1x * d1x + d1y * d1y
            hess = max(sp2 - d2x * dx - d2y * dy, 0.2 * sp2)
            s = red + min(max(g / hess, -max_step), max_step)
            if not fit.closed:
                s = min(max(s, 0.0), fit.length)
            moved = s - red
            ok = abs(moved) < tol
            if ok:
                break
        sp = math.sqrt(sp2)
        e_c = (d1x * dy - d1y * dx) / sp
        e_l = g / sp
        kappa = (d1x * d2y - d1y * d2x) / (sp2 * sp)
        return s, e_c - kappa * e_l * moved, e_l + (kappa * e_c - 1.0) * moved, ok


class _FrameFn:
    """Compiled :meth:`Centerline.frame` of ``n`` points with its own input buffers: one
    per road object and thread (:meth:`Centerline._frame_compiled`), so two controllers
    in two threads never fill the same buffers. The compiled function is shared (code,
    no state: each buffer object has its own work memory)."""

    def __init__(self, fn: ca.Function, n: int):
        self.n = n
        self.filled = False  # the road's constant inputs (offsets, widths) not yet set
        self.coeffs, self.extra = np.zeros((n, 36)), np.zeros((n, 5))
        self._buf, self._eval = fn.buffer()
        self._buf.set_arg(0, memoryview(self.coeffs))
        self._buf.set_arg(1, memoryview(self.extra))

    def __call__(self) -> np.ndarray:
        out = np.empty((self.n, 13))  # fresh: a returned frame stays valid
        self._buf.set_res(0, memoryview(out))
        self._eval()
        return out


_FRAME_FNS: dict[int, ca.Function] = {}  # registered sizes -> compiled code (no buffers)
_FRAME_LOCK = threading.Lock()


def _frame_function(n: int) -> ca.Function:
    """The compiled frame of ``n`` points (:func:`_frame_point` mapped)."""
    return compiled(_frame_point().map(n))


def _frame_point() -> ca.Function:
    """The frame of one point (road-independent: the spline coefficients of the point's
    interval are an input). Inputs are the 36 coefficients (a row of the interval table)
    and ``[u, s, Φ offset, w_L, w_R]``; the output row is
    ``[s, x, y, Φ, κ, p_L (2), p_R (2), t (2), n (2)]``, the operations of the NumPy path
    (Horner's scheme, then the frame)."""
    k, e = ca.SX.sym("k", 36), ca.SX.sym("e", 5)
    u = e[0]
    x, y, phi, dx, dy, ddx, ddy = (((k[r] * u + k[9 + r]) * u + k[18 + r]) * u + k[27 + r]
                                   for r in (0, 1, 2, 3, 4, 6, 7))
    sp = ca.sqrt(dx * dx + dy * dy)
    tx, ty = dx / sp, dy / sp
    kappa = (dx * ddy - dy * ddx) / (sp * sp * sp)
    row = ca.vertcat(e[1], x, y, phi + e[2], kappa, x - e[3] * ty, y + e[3] * tx,
                     x + e[4] * ty, y - e[4] * tx, tx, ty, -ty, tx)
    return ca.Function("road_frame", [k, e], [row])


def register_frame_size(n: int) -> None:
    """Evaluate :meth:`Centerline.frame` of ``n`` points (1-D) in compiled code from now on
    (a controller registers its N+1; other sizes keep the NumPy path). Compiles it now;
    each road object then gets its own buffers per thread on its first such call.
    Thread-safe."""
    n = int(n)
    if n >= 2 and n not in _FRAME_FNS:
        with _FRAME_LOCK:
            if n not in _FRAME_FNS:
                _FRAME_FNS[n] = _frame_function(n)


def _as_frame(out: np.ndarray) -> PathFrame:
    """The :class:`PathFrame` of a frame table (n, 13) (views of its columns; the table is
    the frame's ``table``, whose first 9 columns are :meth:`PathFrame.columns`)."""
    frame = _TableFrame(out[:, 0], out[:, 1:3], out[:, 9:11], out[:, 11:13], out[:, 3],
                        out[:, 4], out[:, 5:7], out[:, 7:9])
    frame.table = out
    return frame


def _kappa(out: np.ndarray) -> np.ndarray:
    """Signed curvature [1/m] from table rows (9, n)."""
    return (out[3] * out[7] - out[4] * out[6]) / np.hypot(out[3], out[4]) ** 3


_XY_ROWS = (0, 1, 3, 4, 6, 7)  # x, y and their first and second derivatives (table rows)
_HEADING_ROW = 2

_ROT90 = np.array([[0.0, 1.0], [-1.0, 0.0]])  # row vector t @ _ROT90 = t rotated by +90°


__all__ = ["Centerline", "Frenet", "PathFrame", "Width", "register_frame_size"]
