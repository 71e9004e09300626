"""The predecessor estimator of the ACC regime: a Kalman filter in path coordinates.

Paper Section IV-B: in the *unsafe* regime "the predecessor state is reconstructed through
the simple velocity model ..., where the prediction is fed by ideal radar-like
measurements, while any available V2V information can only be used as an auxiliary
correction source". :class:`PredecessorEstimator` is that filter. Its prediction over the
horizon, :meth:`~PredecessorEstimator.predict_horizon`, is the front-car progress mean
μ_s,front and σ of the rear-end chance constraint (Section III-B 3, eq. 13), exactly the
pair a V2V reconstruction (:class:`~platoonmpc.platoon.neighbour.NeighbourPrediction`
``s``, ``sigma_s``) gives, so the controller core is the same in every regime.

Model
-----
State ``x = [s_p, v_p]``: the predecessor's progress [m] on the common reference and its
path speed [m/s]; constant velocity driven by white acceleration of power spectral density
``q`` (continuous white-noise acceleration, Bar-Shalom, Li & Kirubarajan, *Estimation
with Applications to Tracking and Navigation*, 2001, Sec. 6.2.2)::

    F(T) = [[1, T], [0, 1]],   Q(T) = q [[T³/3, T²/2], [T²/2, T]].

Why two states and not ``[s_p, v_p, a_p]``: it is the paper's "simple velocity model";
the radar measures range and range rate, not acceleration, so an acceleration state would
be estimated from differences of 0.1 m/s-noisy range rates and, extrapolated
quadratically over the 2 s horizon, would amplify that noise into the constraint; and the
paper attributes the ACC regime's larger overshoot toward the rear (Fig. 5) to exactly
this simplification, which a faithful reproduction keeps. The unmodelled acceleration is
covered by ``q``: σ_s grows like ``(q τ³/3)^½`` along the horizon.

Measurements
------------
* Radar (:class:`~platoonmpc.estimation.radar.RadarReturn`), as a direct measurement of
  the state (``H = I``)::

      s_p = s_ego + range + (L_ego + L_p)/2,     v_p = v_ego + range_rate,
      R = diag(σ_r², σ_ṙ²)  (the radar's configured σ).

  ``s_ego``, ``v_ego`` are the ego's own progress and path speed estimates (inputs: the
  ego knows itself; :func:`path_speed` gives ``ṡ`` from the 6-state). The bumper-to-
  bumper range plus the two half-lengths is the CoG-to-CoG distance along the path:
  exact on a straight with both cars on the path and aligned; on an arc of radius ρ the
  chord is shorter than the arc by ``d³/(24ρ²)`` (3 mm at d = 20 m, ρ = 350 m), and a
  lateral offset ``e`` between the cars lengthens the range by ≈ ``e²/(2d)`` (2.5 cm for
  1 m at 20 m). ``L_p`` is ``assumed_length_m`` until the car sets the predecessor's
  broadcast length (:meth:`~PredecessorEstimator.set_predecessor_length`).
* V2V (:meth:`~PredecessorEstimator.correct_v2v`): node 0 of the predecessor's
  re-aligned broadcast as a second direct measurement with its own covariance, applied
  only when its normalised innovation passes a χ² gate (counted either way).

Track management: the first radar return initialises the track; without a return the
filter coasts (prediction only, covariance growing, ``track_age_s`` counting); a return
whose pseudo-progress jumps by more than ``reset_gate_m`` from the prediction is a new
target (a cut-in, a lane change) and restarts the track from it.

Cost: one :meth:`~PredecessorEstimator.step` is a handful of float operations (closed-form
2×2 algebra, no NumPy), a few microseconds; :meth:`~PredecessorEstimator.predict_horizon`
two vector expressions on cached horizon times, evaluated node by node in one call of a
small extension module (:func:`platoonmpc.codegen.compiled_extension`, compiled at first
use; ≈ 10 NumPy calls' overhead saved) with NumPy's operations in its order and
floating-point contraction off, so with its numbers bit for bit; without a compiler or
Python's headers, or where a result is not finite or a variance negative (NumPy decides,
and warns), the NumPy expressions run (tests/estimation compare both).
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
from pydantic import Field

from ..codegen import compiled_extension
from ..config import Frozen
from ..vehicle.params import VehicleParams
from .radar import RadarConfig, RadarReturn

_DEFAULT_LENGTH_M = VehicleParams.model_fields["length_m"].default  # the paper car
_R_FLOOR = 1e-12  # [m², (m/s)²]: an ideal (σ = 0) sensor must not make S singular


class PredecessorConfig(Frozen):
    """Configuration of the predecessor Kalman filter (paper Section IV-B).

    Build it with :func:`platoonmpc.config.build` to get a
    :class:`~platoonmpc.errors.ConfigError` naming the field.
    """

    q_m2_s3: float = Field(
        1.0, gt=0, le=1e3, description="white-acceleration PSD q [m²/s³]; √(q T) ≈ the "
        "speed change per step the model expects (0.32 m/s per 0.1 s by default)")
    assumed_length_m: float = Field(
        _DEFAULT_LENGTH_M, gt=0, le=30, description="predecessor length L_p until it is "
        "known from V2V [m]")
    init_sigma_s_m: float | None = Field(
        None, gt=0, le=1e3, description="initial σ of s_p [m]; None: the radar's σ_r (the "
        "first return's own accuracy)")
    init_sigma_v_mps: float | None = Field(
        None, gt=0, le=1e3, description="initial σ of v_p [m/s]; None: the radar's σ_ṙ")
    reset_gate_m: float = Field(
        3.0, gt=0, le=1e3, description="radar pseudo-progress innovation beyond which the "
        "return is a new target and the track restarts [m]")
    v2v_gate_prob: float = Field(
        0.99, gt=0, lt=1, description="χ² gate of the V2V correction: accepted when its "
        "NIS is below the χ² quantile of this probability (2 dof; 1 without speed)")
    v2v_min_sigma_s_m: float = Field(
        0.1, ge=0, le=1e3, description="floor on the σ_s a V2V correction is trusted "
        "with [m]")
    v2v_min_sigma_v_mps: float = Field(
        0.1, ge=0, le=1e3, description="floor on its σ_v [m/s]")
    braking_preview: bool = Field(
        True, description="extrapolate a measured deceleration over the horizon (beyond "
        "the paper's constant-velocity prediction: a radar-only follower otherwise reacts "
        "to an emergency brake only once the gap has shrunk)")
    decel_tau_s: float = Field(
        0.08, gt=0, le=10, description="time constant of the low-pass deceleration "
        "estimate from the filtered speed [s]")
    decel_deadband_mps2: float = Field(
        0.3, ge=0, le=10, description="deceleration below which the prediction stays at "
        "constant velocity [m/s²]")
    decel_hold_s: float = Field(
        0.5, gt=0, le=10, description="how long the prediction holds a measured "
        "deceleration before constant velocity [s] (a braking predecessor is not assumed "
        "to brake to a stop)")


class PredecessorEstimator:
    """Kalman filter of the predecessor's ``[s_p, v_p]`` on the common reference.

    Parameters
    ----------
    cfg : PredecessorConfig
        Filter configuration.
    radar : RadarConfig
        The ego radar's configuration: its σ_r, σ_ṙ are the measurement noise R.
    ego_length_m : float
        Length of the ego [m] (the radar sits at its front bumper).

    Attributes
    ----------
    x_ : ndarray (2,)
        Current estimate ``[s_p, v_p]`` [m, m/s] at time ``t_`` (a copy).
    P_ : ndarray (2, 2)
        Its covariance [m², m²/s, m²/s²] (a copy).
    t_ : float
        Time [s] of the estimate (the last :meth:`step`).
    nis_ : float
        Normalised innovation squared of the last radar update (NaN after an
        initialisation, a reset or a coast).
    resets, v2v_accepted, v2v_rejected, v2v_no_track : int
        Track restarts; V2V corrections applied, refused by the gate, and received while
        there was no radar track (V2V never starts a track: it is only auxiliary).
    """

    def __init__(self, cfg: PredecessorConfig, radar: RadarConfig, *,
                 ego_length_m: float = _DEFAULT_LENGTH_M) -> None:
        if not 0 < ego_length_m <= 30:
            raise ValueError(f"ego_length_m must be in (0, 30] m, got {ego_length_m!r}")
        self.cfg = cfg
        self.ego_length_m = float(ego_length_m)
        self.predecessor_length_m = cfg.assumed_length_m
        self._q = cfg.q_m2_s3
        self._r = (max(radar.sigma_range_m ** 2, _R_FLOOR),
                   max(radar.sigma_range_rate_mps ** 2, _R_FLOOR))
        self._p0 = (self._r[0] if cfg.init_sigma_s_m is None else cfg.init_sigma_s_m ** 2,
                    self._r[1] if cfg.init_sigma_v_mps is None else cfg.init_sigma_v_mps ** 2)
        # χ² quantiles in closed form: 2 dof is exponential, 1 dof a squared normal.
        self._gate2 = -2.0 * math.log1p(-cfg.v2v_gate_prob)
        self._gate1 = NormalDist().inv_cdf(0.5 + 0.5 * cfg.v2v_gate_prob) ** 2
        self._horizons: dict[tuple[int, float], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the track (and the counters)."""
        self._s = self._v = math.nan
        self._a = self._b = self._c = math.nan   # P = [[a, b], [b, c]]
        self.t_ = math.nan
        self._t_radar = math.nan
        self.nis_ = math.nan
        self.resets = self.v2v_accepted = self.v2v_rejected = self.v2v_no_track = 0
        self.decel_ = 0.0  # low-pass estimate of the predecessor's acceleration [m/s²]

    @property
    def initialised(self) -> bool:
        """Whether a radar return has started a track."""
        return not math.isnan(self._s)

    @property
    def track_age_s(self) -> float:
        """Time [s] since the last radar update (0 right after one; inf without a track)."""
        return math.inf if not self.initialised else self.t_ - self._t_radar

    @property
    def braking(self) -> bool:
        """Whether the deceleration estimate is beyond the dead-band (the predecessor is
        braking: the condition of the braking preview, whether or not it is on)."""
        return self.initialised and self.decel_ + self.cfg.decel_deadband_mps2 < 0.0

    @property
    def x_(self) -> np.ndarray:
        """Estimate ``[s_p, v_p]`` [m, m/s] at ``t_`` (a copy)."""
        return np.array([self._s, self._v])

    @property
    def P_(self) -> np.ndarray:
        """Its 2×2 covariance (a copy)."""
        return np.array([[self._a, self._b], [self._b, self._c]])

    def set_predecessor_length(self, length_m: float) -> None:
        """Use ``length_m`` [m] as ``L_p`` in the radar measurement from now on (e.g. the
        length the predecessor broadcasts; the car decides whether to believe it)."""
        if not 0 < length_m <= 30:
            raise ValueError(f"length_m must be in (0, 30] m, got {length_m!r}")
        self.predecessor_length_m = float(length_m)

    # ------------------------------------------------------------------ filter
    def step(self, t: float, s_ego: float, v_ego: float, ret: RadarReturn | None) -> bool:
        """Advance to time ``t`` [s] and apply the radar return, if any.

        Parameters
        ----------
        t : float
            Current time [s], ≥ the previous step's.
        s_ego, v_ego : float
            The ego's own progress [m] on the common reference and path speed [m/s] at
            ``t`` (its own estimate).
        ret : RadarReturn or None
            This step's radar return; ``None`` coasts.

        Returns
        -------
        bool
            Whether a radar return was used (an update, an initialisation or a reset).
        """
        t = float(t)
        if self.initialised:
            dt = t - self.t_
            if dt < 0:
                raise ValueError(f"time went backwards: t = {t!r} s < t_ = {self.t_!r} s")
            self._predict(dt)
        self.t_ = t
        if ret is None:
            self.nis_ = math.nan
            return False
        ys = float(s_ego) + float(ret.range_m) + 0.5 * (self.ego_length_m
                                                        + self.predecessor_length_m)
        yv = float(v_ego) + float(ret.range_rate_mps)
        v_before, t_before = self._v, self._t_radar
        if not self.initialised:
            self._start(t, ys, yv)
        elif abs(ys - self._s) > self.cfg.reset_gate_m:
            self.resets += 1
            self._start(t, ys, yv)
        else:
            self.nis_ = self._update(ys, yv, *self._r)
            if math.isfinite(t_before) and t > t_before:  # filtered speed's derivative
                h = t - t_before
                a_raw = (self._v - v_before) / h
                w = h / (self.cfg.decel_tau_s + h)
                self.decel_ += w * (a_raw - self.decel_)
        self._t_radar = t
        return True

    def correct_v2v(self, s: float, sigma_s: float, v: float | None = None,
                    sigma_v: float | None = None) -> bool:
        """Auxiliary correction by the predecessor's broadcast at the current time ``t_``.

        Parameters
        ----------
        s, sigma_s : float
            Progress mean [m] and σ [m] of node 0 of the predecessor's re-aligned V2V
            prediction (:class:`~platoonmpc.platoon.neighbour.NeighbourPrediction`), i.e.
            at ``t_``; σ is floored at ``v2v_min_sigma_s_m``.
        v, sigma_v : float, optional
            Path speed [m/s] and σ [m/s] (see :func:`v2v_measurement`); without them the
            correction is on the progress alone. σ is floored at ``v2v_min_sigma_v_mps``.

        Returns
        -------
        bool
            True if applied; False if refused by the χ² gate (``v2v_rejected``) or if
            there is no radar track yet (``v2v_no_track``).
        """
        if not self.initialised:
            self.v2v_no_track += 1
            return False
        rs = max(float(sigma_s), self.cfg.v2v_min_sigma_s_m) ** 2
        if v is None:
            rs = max(rs, _R_FLOOR)
            nu, S = float(s) - self._s, self._a + rs
            if nu * nu / S > self._gate1:
                self.v2v_rejected += 1
                return False
            k1, k2 = self._a / S, self._b / S
            self._s += k1 * nu
            self._v += k2 * nu
            self._a, self._b, self._c = (self._a - k1 * self._a, self._b - k1 * self._b,
                                         self._c - k2 * self._b)
            self.v2v_accepted += 1
            return True
        if sigma_v is None:
            raise ValueError("sigma_v is required with v")
        rv = max(max(float(sigma_v), self.cfg.v2v_min_sigma_v_mps) ** 2, _R_FLOOR)
        rs = max(rs, _R_FLOOR)
        if self._update(float(s), float(v), rs, rv, gate=self._gate2) > self._gate2:
            self.v2v_rejected += 1
            return False
        self.v2v_accepted += 1
        return True

    def predict_horizon(self, n_nodes: int, Ts: float) -> tuple[np.ndarray, np.ndarray]:
        """Mean and σ of ``s_p`` at ``t_ + i·Ts``, ``i = 0 … n_nodes − 1`` (eq. 13's front car).

        Constant velocity from the current estimate (with ``braking_preview``, a
        deceleration estimate beyond the dead-band is held for ``decel_hold_s`` or until
        standstill, then the speed reached is held); the
        variance is the propagated
        ``P_ss(τ) = P_ss + 2τ P_sv + τ² P_vv + q τ³/3``, so σ grows along the horizon.

        Parameters
        ----------
        n_nodes : int
            The controller's N + 1, ≥ 1.
        Ts : float
            Node spacing [s], > 0.

        Returns
        -------
        s, sigma_s : ndarray (n_nodes,)
            [m]; ``Context.front_s`` and ``Context.front_sigma`` of the controller.

        Raises
        ------
        RuntimeError
            Without a track (no radar return yet).
        """
        if not self.initialised:
            raise RuntimeError("no predecessor track: no radar return yet")
        tau = self._horizons.get((n_nodes, Ts))  # (equal numbers find the int, float key)
        if tau is None:
            key = (int(n_nodes), float(Ts))
            if key[0] < 1 or not key[1] > 0:
                raise ValueError(f"need n_nodes >= 1 and Ts > 0, got {n_nodes!r}, {Ts!r}")
            t1 = np.arange(key[0]) * key[1]
            tau = self._horizons[key] = (t1, t1 * t1, self._q * (t1 ** 3 / 3.0))
        t1, t2, qt3 = tau
        a = self.decel_ + self.cfg.decel_deadband_mps2
        braking = self.cfg.braking_preview and a < 0.0 and self._v > 0.0
        if braking:  # braking at a until standstill, then held (cars do not reverse)
            tb = min(self._v / -a, self.cfg.decel_hold_s)  # braking ends: stop or hold time
            v_end = self._v + a * tb
        else:
            tb = v_end = 0.0
        calls = _CALLS[0] if _CALLS else _horizon_calls()
        if calls is not None:  # the expressions below node by node, in one call
            out = np.empty((2, t1.size))
            try:
                done = calls.horizon(t1, t2, qt3, self._s, self._v, braking, a, tb, v_end,
                                     self._a, 2.0 * self._b, self._c, out)
            except (TypeError, ValueError, BufferError):  # numbers it does not take
                done = False
            if done:
                return out[0], out[1]
        if braking:
            tt = np.minimum(t1, tb)
            s = self._s + self._v * tt + 0.5 * a * tt * tt + v_end * (t1 - tt)
        else:
            s = self._s + self._v * t1
        var = self._a + 2.0 * self._b * t1 + self._c * t2 + qt3
        return s, np.sqrt(var)

    def predict_now(self) -> tuple[float, float]:
        """``predict_horizon(1, Ts)``'s one node (now, τ = 0) as floats: the track's
        progress and the σ of its variance (every τ-term of the prediction vanishes
        there, the braking preview's too; a radar check needs node 0 only)."""
        if not self.initialised:
            raise RuntimeError("no predecessor track: no radar return yet")
        var = self._a
        return float(self._s), math.sqrt(var) if var >= 0.0 else math.nan

    # ------------------------------------------------------------------ internals
    def _start(self, t: float, ys: float, yv: float) -> None:
        self._s, self._v = ys, yv
        self.decel_ = 0.0
        self._a, self._b, self._c = self._p0[0], 0.0, self._p0[1]
        self.nis_ = math.nan

    def _predict(self, dt: float) -> None:
        """x ← F x, P ← F P Fᵀ + Q (CWNA, module docstring)."""
        a, b, c, q = self._a, self._b, self._c, self._q
        self._s += self._v * dt
        dt2 = dt * dt
        self._a = a + 2.0 * b * dt + c * dt2 + q * dt2 * dt / 3.0
        self._b = b + c * dt + 0.5 * q * dt2
        self._c = c + q * dt

    def _update(self, ys: float, yv: float, rs: float, rv: float,
                gate: float = math.inf) -> float:
        """Kalman update with ``H = I``, ``R = diag(rs, rv)``; returns the NIS (normalised
        innovation squared). A NIS above ``gate`` leaves the filter unchanged."""
        a, b, c = self._a, self._b, self._c
        n1, n2 = ys - self._s, yv - self._v
        s11, s22 = a + rs, c + rv
        det = s11 * s22 - b * b
        nis = (s22 * n1 * n1 - 2.0 * b * n1 * n2 + s11 * n2 * n2) / det
        if nis > gate:
            return nis
        # K = P S⁻¹ in closed form; S⁻¹ = [[s22, −b], [−b, s11]] / det.
        k11, k12 = (a * s22 - b * b) / det, (b * s11 - a * b) / det
        k21, k22 = (b * s22 - c * b) / det, (c * s11 - b * b) / det
        self._s += k11 * n1 + k12 * n2
        self._v += k21 * n1 + k22 * n2
        # P ← (I − K) P; the off-diagonal is averaged so P stays exactly symmetric.
        na = a - (k11 * a + k12 * b)
        nb = 0.5 * ((b - (k11 * b + k12 * c)) + (b - (k21 * a + k22 * b)))
        nc = c - (k21 * b + k22 * c)
        self._a, self._b, self._c = na, nb, nc
        return nis


def path_speed(state6, heading: float, kappa: float, e_c: float) -> float:
    """Progress rate ṡ [m/s] of a car on the reference (Frenet kinematics).

    ``ṡ = (v_x cos(φ − Φ) − v_y sin(φ − Φ)) / (1 − κ e_c)`` with the car's 6-state
    ``[X, Y, φ, v_x, v_y, ω]``, the path heading Φ [rad], curvature κ [1/m] and the car's
    contouring offset e_c [m] at its projection (Section III-A's path quantities).
    """
    dphi = float(state6[2]) - heading
    return ((float(state6[3]) * math.cos(dphi) - float(state6[4]) * math.sin(dphi))
            / (1.0 - kappa * e_c))


def v2v_measurement(pred, Ts: float, sigma_v_mps: float = 0.5) -> tuple[float, float, float, float]:
    """``(s, sigma_s, v, sigma_v)`` for :meth:`PredecessorEstimator.correct_v2v` from a
    :class:`~platoonmpc.platoon.neighbour.NeighbourPrediction` re-aligned to now.

    ``s``, ``sigma_s`` are its node 0 [m]; ``v = (s[1] − s[0]) / Ts`` [m/s], the plan's
    first-stage speed. The message carries position covariances only, so the speed's σ
    is the caller's statement ``sigma_v_mps`` [m/s] (the neighbour reconstruction's tail
    speed σ by default). With a single node ``v`` and ``sigma_v`` are None.
    """
    s = pred.s
    if len(s) < 2:
        return float(s[0]), float(pred.sigma_s[0]), None, None
    s0, s1 = float(s[0]), float(s[1])
    return s0, float(pred.sigma_s[0]), float((s1 - s0) / Ts), float(sigma_v_mps)


_HORIZON_SOURCE = r"""
#ifdef __clang__
#pragma clang fp contract(off)
#else
#pragma GCC optimize("fp-contract=off")
#endif
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

/* horizon(t1, t2, qt3, s, v, braking, a, tb, v_end, P_ss, 2 P_sv, P_vv, out):
   PredecessorEstimator.predict_horizon's s and sqrt(var) into out (2 x n), NumPy's
   operations in its order (np.minimum's NaN rule); False where a result is not finite or a
   variance negative (the caller's NumPy path then decides, and warns as it does) */
static PyObject *horizon(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    if (n != 13) {
        PyErr_SetString(PyExc_TypeError, "horizon takes 13 arguments");
        return NULL;
    }
    double s0 = PyFloat_AsDouble(a[3]), v = PyFloat_AsDouble(a[4]);
    int braking = PyObject_IsTrue(a[5]);
    double acc = PyFloat_AsDouble(a[6]), tb = PyFloat_AsDouble(a[7]);
    double v_end = PyFloat_AsDouble(a[8]), pa = PyFloat_AsDouble(a[9]);
    double pb2 = PyFloat_AsDouble(a[10]), pc = PyFloat_AsDouble(a[11]);
    if (PyErr_Occurred()) return NULL;
    Py_buffer b[4];
    int got = 0;
    for (; got < 4; ++got) {
        PyObject *obj = got < 3 ? a[got] : a[12];
        int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (got == 3 ? PyBUF_WRITABLE : 0);
        if (PyObject_GetBuffer(obj, &b[got], flags) < 0) break;
        if (b[got].itemsize != 8 || strcmp(b[got].format, "d") != 0
                || b[got].len != (got == 3 ? 2 : 1) * b[0].len) {
            PyBuffer_Release(&b[got]);
            PyErr_SetString(PyExc_ValueError, "horizon: float64 t1, t2, qt3 (n), out (2, n)");
            break;
        }
    }
    PyObject *res = NULL;
    if (got == 4) {
        const double *t1 = b[0].buf, *t2 = b[1].buf, *qt3 = b[2].buf;
        double *out = b[3].buf, half_a = 0.5 * acc;
        Py_ssize_t m = b[0].len / 8;
        int ok = 1;
        for (Py_ssize_t i = 0; i < m; ++i) {
            double s;
            if (braking) {
                double tt = (t1[i] <= tb || isnan(t1[i])) ? t1[i] : tb;
                s = s0 + v * tt;
                s = s + half_a * tt * tt;
                s = s + v_end * (t1[i] - tt);
            } else {
                s = s0 + v * t1[i];
            }
            double var = pa + pb2 * t1[i];
            var = var + pc * t2[i];
            var = var + qt3[i];
            if (!(var >= 0.0) || isinf(var) || !isfinite(s)) ok = 0;
            out[i] = s;
            out[m + i] = sqrt(var);
        }
        res = ok ? Py_True : Py_False;
        Py_INCREF(res);
    }
    while (got-- > 0) PyBuffer_Release(&b[got]);
    return res;
}

static PyMethodDef methods[] = {
    {"horizon", (PyCFunction)(void (*)(void))horizon, METH_FASTCALL, NULL},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "pmpc_predecessor_calls", NULL, -1,
                                    methods};

PyMODINIT_FUNC PyInit_pmpc_predecessor_calls(void) { return PyModule_Create(&module); }
"""

_CALLS: list = []  # [module or None] once tried


def _horizon_calls():
    """The extension module of :meth:`PredecessorEstimator.predict_horizon`'s expressions,
    or None (no compiler or no Python headers)."""
    if not _CALLS:
        _CALLS.append(compiled_extension("pmpc_predecessor_calls", _HORIZON_SOURCE))
    return _CALLS[0]


__all__ = ["PredecessorConfig", "PredecessorEstimator", "path_speed", "v2v_measurement"]
