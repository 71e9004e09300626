"""The car's own state estimator: an EKF on the controller's prediction model (eq. 1).

:class:`StateEstimator` turns the readings of :class:`~.sensors.Sensors` and the applied
input into the estimate ``x̂ = [X, Y, φ, v_x, v_y, ω]`` that the controller starts its
horizon from.

Model
-----
State ``ξ = [x, e]``: eq. (1)'s state ``x`` augmented with the sensor errors the
:class:`~.sensors.SensorConfig` says the car has (each can be switched off): the gyro bias
``b`` (random walk), the speed scale error ``k`` and the heading mount bias ``b_φ``
(random constants), the GNSS Gauss–Markov error ``(e_X, e_Y)``. They are states because,
treated as white noise, they are not: a 0.2 °/s turn-on bias is four times the gyro's
per-reading σ and persists, a 1.5 m GNSS error correlated over a minute would be averaged
down by the filter as if it were independent from fix to fix; such a filter is
overconfident (tests/estimation/test_state_estimator.py compares the NEES). Prediction
over one ``T_s`` with the input ``u`` held::

    x⁻ = f_nom(x, u)  (eq. 1 by RK4: NominalModel.f_disc),     e⁻ = a ⊙ e,
    P⁻ = F P Fᵀ + G Q_w(v_x) Gᵀ + Q_a,
    F = blkdiag(∂f_nom/∂x (NominalModel.f_disc_jac), diag a),

``a`` = 1 for the constants and the walk, ``exp(−T_s/τ)`` for the GNSS error. The
estimator predicts with exactly the controller's model and its exact Jacobian, never a
hand-derived copy. By default it builds its own ``NominalModel(params, Ts, cfg.n_sub)``:
eq. (1) alone with 10 RK4 sub-steps per 0.1 s, stable at every speed (under the
slip-angle guard eq. 1's lateral/yaw modes decay at up to ≈ 200 1/s; the controller's 2
sub-steps are unstable below ≈ 3 m/s, vehicle/nominal.py). Pass the controller's own model
(e.g. with its low-speed blend) as ``model=`` to predict with exactly what the controller
predicts; a model whose one-step map amplifies perturbations anywhere in 0 … 3 m/s is
refused.

Process noise is the one-step model mismatch, not physics noise. Driving the bundled
dual-track plant (vehicle/plant.py) with smooth, closed-loop-like inputs (|D| ≤ 0.7,
lateral acceleration ≤ 3 m/s², 0–38 m/s, T_s = 0.1 s), the residual ``x_{k+1} −
f_nom(x_k, u_k)`` has an RMS per step of 0.09 m/s in v_x (the plant's brake map and 0.15 s
drive lag), 0.03–0.06 m/s in v_y and 0.01–0.04 rad/s in ω (its 0.1 s steering lag;
largest at 3–6 m/s), and the position and heading residuals are almost entirely their
consequence (correlation 1.0 of the body-frame X residual with v_x's, 0.9 of Y's with
v_y's, 0.98 of φ's with ω's). So the mismatch is modelled as disturbance accelerations
``w = (a_x, a_y, ω̇)`` held over the step (Bar-Shalom, Li & Kirubarajan, *Estimation with
Applications to Tracking and Navigation*, 2001, Sec. 6.3.3, on eq. 1's states), whose
response is ``G w`` with ``G = ∫ Φ(T_s, s) ds E ≈ (T_s/2)(I + F) E`` (trapezoid rule, on
the model's own Jacobian), ``Q_w = diag(q_accel_*)²``: σ = 1.0, 0.6, 0.4 by default
(from the residuals: 0.9 m/s², 0.4–0.6 m/s², 0.2–0.4 rad/s²). ``Q_a`` adds small
independent position and heading floors (what the correlation leaves: ≈ 0.4–1.3 mm and
0.5 mrad per step) and the error states' own noise.

**Near standstill** eq. (1) is not the car: its brakes push a car at rest backwards
(−7.7 m/s² at D = −1) and, under the slip-angle guard, its tyres turn a car at rest whose
wheels are turned. Below ``low_speed_mps`` the disturbance variances grow smoothly (a
smoothstep in the predicted v_x) by the ``q_low_*`` terms, so there the filter follows
the speed sensor and the gyro rather than the model; and since the cars do not reverse, an
estimate with v_x below ``vx_floor_mps`` is projected onto it (the covariance-weighted
projection of the mean, Simon, "Kalman filtering with state constraints: a survey of
linear and nonlinear algorithms", IET Control Theory Appl. 4(8), 2010). The base Q
already makes the filter lean on the speed sensor at rest, so at standstill v̂_x is that
sensor's noise, clipped at 0 (measured on the dual-track plant braked to a stop: RMS
0.01–0.03 m/s for no to 3× the default inflation, with the 0.05 m/s sensor).

Measurements
------------
Each slot of a :class:`~.sensors.Measurement` reads one state::

    X, Y:  h = X + e_X, Y + e_Y,     φ:  h = φ + b_φ  (innovation wrapped to (−π, π];
                                                      φ̂ itself stays continuous),
    v_x, v_y:  h = (1 + k) v_x, (1 + k) v_y,          ω:  h = ω + b,

with ``R`` the reading's σ² plus, for an error that is not a state, that error's variance
(the error is then treated as white). The noises are independent, so the slots present are
applied one after another as scalar updates (Joseph form): the stacked update for a linear
``h``, with no matrix inverse. The NIS of a step is the sum of the scalar ν²/S (the
stacked NIS), with as many degrees of freedom as slots used.

**Delayed fixes.** A reading ``age_s ≈ d T_s`` old (a GNSS fix with latency; ages are
rounded to whole steps, as :class:`~.sensors.Sensors` produces them) is applied at its
epoch: the filter keeps its last ``max_delay_steps`` posteriors, inputs and readings,
updates the posterior of step ``k − d`` with the late slots and re-runs the predictions and
updates since. With one step of latency that is one extra prediction-free update per fix.
Older readings are dropped and counted.

Cost: one :meth:`StateEstimator.step` is two compiled CasADi calls through NumPy buffers
(:mod:`platoonmpc.codegen`): the model's ``f_disc_jac``, and one function holding the
covariance prediction, the scalar updates and the projection; a late fix adds one call.
Measured with the default sensors (a fix one step late at every step): ≈ 30 µs median per
step on a shared 2-core machine (tests/estimation/test_state_estimator.py::
test_step_is_cheap prints it).
"""

from __future__ import annotations

import math
from collections import deque
from functools import lru_cache
from typing import NamedTuple

import casadi as ca
import numpy as np
from pydantic import Field

from ..codegen import Buffered, compiled
from ..config import Frozen
from ..vehicle.nominal import NX, NominalModel
from ..vehicle.params import VehicleParams
from .sensors import Measurement, SensorBiases, SensorConfig

_DEG = math.pi / 180.0
_R_FLOOR = 1e-12        # an ideal (σ = 0) reading must not make S singular
_NO_FLOOR = -1e9        # [m/s]: "no v_x floor" for the compiled projection
_STABLE_GROWTH = 1.05   # largest one-step growth accepted for a model below 3 m/s


class EstimatorConfig(Frozen):
    """Configuration of the state EKF (module notes: model, process noise, updates).

    Build it with :func:`platoonmpc.config.build` to get a
    :class:`~platoonmpc.errors.ConfigError` naming the field.
    """

    n_sub: int = Field(10, ge=1, le=50, description="RK4 sub-steps per T_s of the "
                       "estimator's own eq. (1) model (when no model is passed)")
    q_accel_x_mps2: float = Field(1.0, ge=0, le=100, description="σ of the longitudinal "
                                  "disturbance acceleration held over a step [m/s²]")
    q_accel_y_mps2: float = Field(0.6, ge=0, le=100, description="σ of the lateral "
                                  "disturbance acceleration [m/s²]")
    q_yaw_accel_radps2: float = Field(0.4, ge=0, le=100, description="σ of the "
                                      "disturbance yaw acceleration [rad/s²]")
    q_pos_m: float = Field(0.002, ge=0, le=10, description="σ per step of an extra, "
                           "independent X and Y error [m]")
    q_heading_rad: float = Field(0.001, ge=0, le=1, description="σ per step of an extra, "
                                 "independent φ error [rad]")
    low_speed_mps: float = Field(
        2.0, gt=0, le=20, description="speed below which the disturbance accelerations "
        "grow by the q_low_* terms (in full at 0 m/s) [m/s]")
    q_low_accel_x_mps2: float = Field(1.0, ge=0, le=100, description="extra σ of the "
                                      "longitudinal disturbance at standstill [m/s²]")
    q_low_accel_y_mps2: float = Field(0.3, ge=0, le=100, description="extra σ of the "
                                      "lateral disturbance at standstill [m/s²]")
    q_low_yaw_accel_radps2: float = Field(0.3, ge=0, le=100, description="extra σ of the "
                                          "yaw disturbance at standstill [rad/s²]")
    estimate_gyro_bias: bool = Field(True, description="gyro bias as a state (if the "
                                     "sensor has one)")
    estimate_speed_scale: bool = Field(True, description="speed scale error as a state")
    estimate_heading_bias: bool = Field(True, description="heading mount bias as a state")
    estimate_gnss_error: bool = Field(True, description="GNSS Gauss–Markov error as states")
    q_speed_scale: float = Field(0.0, ge=0, le=0.1, description="σ per step of k [-] "
                                 "(0: a constant, as the sensor model has it)")
    vx_floor_mps: float | None = Field(
        0.0, ge=-100, le=10, description="lowest v_x of the estimate (cars do not "
        "reverse) [m/s]; None: unconstrained")
    max_delay_steps: int = Field(5, ge=0, le=100, description="oldest reading applied at "
                                 "its epoch [steps]; older ones are dropped")
    init_sigma_pos_m: float = Field(0.5, gt=0, le=1e4, description="default P0 σ of X, Y [m]")
    init_sigma_heading_rad: float = Field(0.05, gt=0, le=10, description="default P0 σ "
                                          "of φ [rad]")
    init_sigma_speed_mps: float = Field(0.5, gt=0, le=100, description="default P0 σ of "
                                        "v_x, v_y [m/s]")
    init_sigma_yaw_rate_radps: float = Field(0.05, gt=0, le=10, description="default P0 "
                                             "σ of ω [rad/s]")


class Layout(NamedTuple):
    """Where the sensor errors sit in the augmented state of ``n`` entries: gyro bias
    ``ib``, speed scale ``ik``, heading bias ``ih``, GNSS error ``ig`` (X) and ``ig + 1``
    (Y); −1 where not a state."""

    n: int
    ib: int
    ik: int
    ih: int
    ig: int


class _Entry:
    """One step of the history: posterior, the input that led to it, its readings."""

    __slots__ = ("x", "P", "u", "z", "r", "m")

    def __init__(self, x, P, u, z, r, m):
        self.x, self.P, self.u, self.z, self.r, self.m = x, P, u, z, r, m


_N_VARYING = 7
"""The filter function's inputs that change from call to call (the first ones)."""


@lru_cache(maxsize=None)
def _filter_function(lay: Layout) -> ca.Function:
    """The compiled filter algebra (module notes), independent of the vehicle model.

    Inputs ``(x, xm, A, P, z, r, m, Ts, qw, qwl, qa, a, vlow, vfloor)``: the previous
    posterior; the model's prediction ``f_nom(x, u)`` and Jacobian ``A``; the readings,
    their variances, the 0/1 mask of the slots present; then what is constant from step to
    step (:data:`_N_VARYING`: the buffers keep it): the step; the disturbance variances
    (base, extra at standstill), the additive diagonal ``Q_a``, the error states' decay
    ``a`` (n; the first six unused); the standstill ramp's speed; the v_x floor. An update
    without a prediction passes ``xm = x[:6]``, ``A = I``, zero variances and ``a = 1``.
    Outputs ``(x⁺, P⁺, nis)``.
    """
    n, ib, ik, ih, ig = lay
    x, xm, A, P = (ca.SX.sym("x", n), ca.SX.sym("xm", NX), ca.SX.sym("A", NX, NX),
                   ca.SX.sym("P", n, n))
    Ts, vlow, vfloor = ca.SX.sym("Ts"), ca.SX.sym("vlow"), ca.SX.sym("vfloor")
    qw, qwl, qa, a = (ca.SX.sym("qw", 3), ca.SX.sym("qwl", 3), ca.SX.sym("qa", n),
                      ca.SX.sym("a", n))
    z, r, m = ca.SX.sym("z", NX), ca.SX.sym("r", NX), ca.SX.sym("m", NX)

    F = ca.SX.eye(n)
    F[:NX, :NX] = A
    xp = xm
    if n > NX:
        for i in range(NX, n):
            F[i, i] = a[i]
        xp = ca.vertcat(xm, a[NX:] * x[NX:])
    tt = ca.fmin(ca.fmax(xp[3] / vlow, 0.0), 1.0)
    standstill = 1.0 - tt * tt * (3.0 - 2.0 * tt)     # 1 at rest, 0 from vlow on (C¹)
    E = ca.SX.zeros(n, 3)
    E[3, 0] = E[4, 1] = E[5, 2] = 1.0
    G = 0.5 * Ts * (ca.SX.eye(n) + F) @ E              # ∫Φ ds E by the trapezoid rule
    Pp = F @ P @ F.T + G @ ca.diag(qw + standstill * qwl) @ G.T + ca.diag(qa)
    Pp = 0.5 * (Pp + Pp.T)

    xs = ca.SX.sym("xs", n)

    def err(i):
        return xs[i] if i >= 0 else 0.0
    scale = 1.0 + err(ik)
    hs = [xs[0] + err(ig), xs[1] + err(ig + 1 if ig >= 0 else -1), xs[2] + err(ih),
          scale * xs[3], scale * xs[4], xs[5] + err(ib)]
    eye = ca.SX.eye(n)
    xo, Po, nis = xp, Pp, 0.0
    for j, hj in enumerate(hs):
        hv, H = ca.Function(f"h{j}", [xs], [hj, ca.jacobian(hj, xs)])(xo)
        nu = z[j] - hv
        if j == 2:   # heading: the innovation on the circle
            nu = ca.atan2(ca.sin(nu), ca.cos(nu))
        PHt = Po @ H.T
        S = H @ PHt + r[j]
        K = m[j] * PHt / S
        xo = xo + K * nu
        IKH = eye - K @ H
        Po = IKH @ Po @ IKH.T + r[j] * (K @ K.T)
        nis = nis + m[j] * nu * nu / S
    Po = 0.5 * (Po + Po.T)
    # v_x floor: move the mean onto v_x = floor along P's column (mean-only projection)
    viol = xo[3] - vfloor
    xo = ca.if_else(viol < 0, xo - Po[:, 3] * (viol / Po[3, 3]), xo)
    name = f"state_ekf_{n}_" + "_".join(str(i + 1) for i in lay[1:])   # 0: not a state
    fn = ca.Function(name, [x, xm, A, P, z, r, m, Ts, qw, qwl, qa, a, vlow, vfloor],
                     [ca.densify(xo), ca.densify(Po), nis])
    return compiled(fn)


class StateEstimator:
    """Extended Kalman filter of the car's eq. (1) state (module notes).

    Parameters
    ----------
    params : VehicleParams
        The car's nominal parameters (the controller's).
    Ts : float
        Step [s] between :meth:`step` calls (the control period, 0.1 s in the paper).
    cfg : EstimatorConfig, optional
        Filter configuration (defaults if None).
    sensor_cfg : SensorConfig, optional
        The sensors: their σ (used when a reading carries none), which errors they have
        and how these evolve (defaults if None).
    model : NominalModel, optional
        The prediction model, with ``model.Ts == Ts``. Default: eq. (1) with
        ``cfg.n_sub`` RK4 sub-steps.

    Attributes
    ----------
    layout : Layout
        Indices of the augmented state.
    t_ : float
        Time [s] of the estimate.
    nis_, nis_dof_ : float, int
        NIS of the last :meth:`step` (all its slots, delayed ones at their epoch) and its
        degrees of freedom (NaN, 0 without readings).
    dropped_late : int
        Readings older than ``max_delay_steps`` (or than the history), not applied.
    """

    def __init__(self, params: VehicleParams, Ts: float, cfg: EstimatorConfig | None = None,
                 sensor_cfg: SensorConfig | None = None, *,
                 model: NominalModel | None = None) -> None:
        self.cfg = cfg = cfg if cfg is not None else EstimatorConfig()
        self.sensor_cfg = sc = sensor_cfg if sensor_cfg is not None else SensorConfig()
        self.Ts = float(Ts)
        if not 0 < self.Ts <= 1.0:
            raise ValueError(f"Ts must be in (0, 1] s, got {Ts!r}")
        if model is None:
            model = NominalModel(params, self.Ts, cfg.n_sub)
        elif abs(model.Ts - self.Ts) > 1e-12:
            raise ValueError(f"model.Ts ({model.Ts} s) must equal Ts ({self.Ts} s)")
        _check_low_speed_stability(model)
        self.model = model
        self.layout, has, extras = _error_states(cfg, sc, self.Ts)
        lay, n = self.layout, self.layout.n
        gyro, head = sc.gyro_bias_sigma_dps * _DEG, sc.heading_bias_sigma_deg * _DEG
        self._prior_var = np.array([e[0] for e in extras])
        self._jac = Buffered(compiled(_dense_jacobian(model)))
        self._qw = np.array([cfg.q_accel_x_mps2, cfg.q_accel_y_mps2,
                             cfg.q_yaw_accel_radps2]) ** 2
        self._qwl = np.array([cfg.q_low_accel_x_mps2, cfg.q_low_accel_y_mps2,
                              cfg.q_low_yaw_accel_radps2]) ** 2
        self._qa = np.array([cfg.q_pos_m ** 2, cfg.q_pos_m ** 2, cfg.q_heading_rad ** 2,
                             0.0, 0.0, 0.0] + [e[2] for e in extras])
        self._decay = np.array([1.0] * NX + [e[1] for e in extras])
        self._ones, self._zeros, self._z3, self._eye6 = (np.ones(n), np.zeros(n),
                                                         np.zeros(3), np.eye(NX))
        self._vfloor = _NO_FLOOR if cfg.vx_floor_mps is None else float(cfg.vx_floor_mps)
        # the filter through two sets of buffers, their constant inputs filled once: a
        # prediction and update, and an update alone (no time passes)
        self._kf_predict = _with_constants(_filter_function(lay), (
            self.Ts, self._qw, self._qwl, self._qa, self._decay, cfg.low_speed_mps,
            self._vfloor))
        self._kf_update = _with_constants(_filter_function(lay), (
            self.Ts, self._z3, self._z3, self._zeros, self._ones, cfg.low_speed_mps,
            self._vfloor))
        self._masks: dict = {}  # (present, steps) of a reading -> its masks (_split)
        # an error that is not a state joins R as white noise: its variance
        self._sigma_cfg = np.nan_to_num(np.array(sc.white_sigma()))
        self._r_extra = np.array([0.0 if has["gnss"] else sc.gnss_bias_sigma_m ** 2] * 2
                                 + [0.0 if has["head"] else head ** 2, 0.0, 0.0,
                                    0.0 if has["gyro"] else gyro ** 2])   # turn-on part
        self._r_scale = 0.0 if has["scale"] else sc.speed_scale_sigma ** 2  # × v_x²
        self._hist: deque[_Entry] = deque(maxlen=cfg.max_delay_steps + 1)
        self.dropped_late = 0
        self.reset(np.zeros(NX))

    # ------------------------------------------------------------------ state
    @property
    def x_(self) -> np.ndarray:
        """Augmented estimate ``[X, Y, φ, v_x, v_y, ω, errors…]`` (a copy; see
        :attr:`layout`)."""
        return self._hist[-1].x.copy()

    @property
    def P_(self) -> np.ndarray:
        """Its covariance (n, n) (a copy)."""
        return self._hist[-1].P.copy()

    @property
    def P_hat(self) -> np.ndarray:
        """The covariance (6, 6) of :attr:`x_hat` (a copy of that block of :attr:`P_`)."""
        return self._hist[-1].P[:NX, :NX].copy()

    @property
    def x_hat(self) -> np.ndarray:
        """The eq. (1) state estimate ``[X, Y, φ, v_x, v_y, ω]`` (a copy)."""
        return self._hist[-1].x[:NX].copy()

    @property
    def sensor_errors_(self) -> SensorBiases:
        """The estimated sensor errors, NaN where not a state (compare with
        :attr:`~.sensors.Sensors.biases`)."""
        x, lay = self._hist[-1].x, self.layout

        def at(i):
            return float(x[i]) if i >= 0 else math.nan
        return SensorBiases(at(lay.ib), at(lay.ik), at(lay.ih),
                            (at(lay.ig), at(lay.ig + 1 if lay.ig >= 0 else -1)))

    def reset(self, x0, P0=None, *, t0: float = 0.0) -> None:
        """Start from ``x0`` at time ``t0`` [s] and forget the history.

        Parameters
        ----------
        x0 : array (6,) or (n,)
            Eq. (1) state (the sensor errors then start at 0) or the augmented state.
        P0 : array (6,), (n,), (6, 6) or (n, n), optional
            Covariance or its diagonal (variances). The error block, when not given, is
            the sensors' prior (their σ²). Default: the configuration's ``init_sigma_*``.
        t0 : float
            Time of ``x0`` [s]: the next :meth:`step` expects a reading at ``t0 + Ts``,
            or at ``t0`` with ``u_applied=None``.
        """
        n, cfg = self.layout.n, self.cfg
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.size not in (NX, n) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be {NX} or {n} finite values, got {x0!r}")
        x = np.zeros(n)
        x[:x0.size] = x0
        P = np.diag(np.r_[[cfg.init_sigma_pos_m ** 2] * 2, cfg.init_sigma_heading_rad ** 2,
                          [cfg.init_sigma_speed_mps ** 2] * 2,
                          cfg.init_sigma_yaw_rate_radps ** 2,
                          np.maximum(self._prior_var, _R_FLOOR)])
        if P0 is not None:
            P0 = np.asarray(P0, dtype=float)
            if P0.shape not in ((NX,), (n,), (NX, NX), (n, n)):
                raise ValueError(f"P0 must have shape ({NX},), ({n},), ({NX}, {NX}) or "
                                 f"({n}, {n}), got {P0.shape}")
            P0 = np.diag(P0) if P0.ndim == 1 else P0
            if not (np.all(np.isfinite(P0)) and np.allclose(P0, P0.T)
                    and np.linalg.eigvalsh(P0).min() >= 0):
                raise ValueError("P0 must be a finite symmetric positive semi-definite matrix")
            k = P0.shape[0]
            P[:k, :k] = P0
        self._hist.clear()
        self._hist.append(_Entry(x, P, None, np.zeros(NX), np.ones(NX), np.zeros(NX)))
        self.t_ = float(t0)
        self.nis_, self.nis_dof_ = math.nan, 0

    # ------------------------------------------------------------------ filter
    def step(self, u_applied, measurement: Measurement | None) -> np.ndarray:
        """Advance by one ``Ts`` with the input applied over it and apply the readings.

        Parameters
        ----------
        u_applied : array (2,) or None
            ``[D, δ]`` held from ``t_`` to ``t_ + Ts``; None: no time passes (apply
            ``measurement`` at ``t_``, e.g. the first reading).
        measurement : Measurement or None
            The readings at the new time (None: predict only). A slot without σ (NaN)
            uses the sensor configuration's.

        Returns
        -------
        ndarray (6,)
            The estimate ``x̂ = [X, Y, φ, v_x, v_y, ω]`` at the new time.
        """
        predict = u_applied is not None
        t_new = self.t_ + self.Ts if predict else self.t_
        if measurement is None:
            cur = z = r = None
            late = ()
        else:
            if abs(measurement.t - t_new) > 1e-6:
                raise ValueError(f"measurement at t = {measurement.t!r} s, expected "
                                 f"{t_new!r} s (one Ts = {self.Ts} s per step)")
            cur, z, r, late = self._split(measurement)
        nis, dof = 0.0, 0
        for d, mask in late:                 # oldest first, at their epochs
            nis_d, dof_d = self._apply_late(d + (not predict), mask, z, r)
            nis, dof = nis + nis_d, dof + dof_d
        last = self._hist[-1]
        m = self._zeros[:NX] if cur is None else cur
        if cur is None:
            z, r = self._zeros[:NX], self._ones[:NX]
        if predict:
            u = np.asarray(u_applied, dtype=float).reshape(2)
            x, P, nis_c = self._predict_update(last.x, last.P, u, z, r, m)
            self._hist.append(_Entry(x, P, u, z, r, m))
        elif cur is not None:
            last.x, last.P, nis_c = self._update(last.x, last.P, z, r, m)
            last.z, last.r, last.m = _merge(last, z, r, m)
        dof_c = 0 if cur is None else int(m.sum())
        if dof_c:
            nis, dof = nis + nis_c, dof + dof_c
        self.t_ = t_new
        self.nis_, self.nis_dof_ = (nis, dof) if dof else (math.nan, 0)
        return self._hist[-1].x[:NX].copy()

    def nees(self, x_true, biases: SensorBiases | None = None) -> float:
        """Normalised estimation error squared ``eᵀ P⁻¹ e`` against the truth.

        Parameters
        ----------
        x_true : array (6,)
            True ``[X, Y, φ, v_x, v_y, ω]`` (the heading error is wrapped).
        biases : SensorBiases, optional
            The true sensor errors (:attr:`~.sensors.Sensors.biases`): with them the error
            includes every error state (dof ``layout.n``); without, only the six eq. (1)
            states with their marginal covariance (dof 6).
        """
        lay, ent = self.layout, self._hist[-1]
        e = ent.x[:NX] - np.asarray(x_true, dtype=float).reshape(NX)
        e[2] = math.remainder(e[2], 2.0 * math.pi)
        idx = list(range(NX))
        if biases is not None:
            truth = [(lay.ib, biases.gyro_radps), (lay.ik, biases.speed_scale),
                     (lay.ih, biases.heading_rad)]
            if lay.ig >= 0:
                truth += [(lay.ig, biases.gnss_m[0]), (lay.ig + 1, biases.gnss_m[1])]
            truth = [(i, v) for i, v in truth if i >= 0]
            e = np.concatenate([e, [ent.x[i] - v for i, v in truth]])
            idx += [i for i, _ in truth]
        P = ent.P[np.ix_(idx, idx)]
        return float(e @ np.linalg.solve(P, e))

    # ------------------------------------------------------------------ internals
    def _split(self, meas: Measurement):
        """Mask of the fresh slots, readings (NaN → 0), variances, late groups."""
        v = meas.values
        present = v == v                                   # not NaN
        z = np.where(present, v, 0.0)
        s = np.where(np.isnan(meas.sigma), self._sigma_cfg, meas.sigma)
        r = s * s + self._r_extra
        if self._r_scale:
            vx2 = self._hist[-1].x[3] ** 2
            r[3] += self._r_scale * vx2
            r[4] += self._r_scale * vx2
        np.maximum(r, _R_FLOOR, out=r)
        steps = np.rint(np.where(present, meas.age_s, 0.0) / self.Ts)
        key = (present.tobytes(), steps.tobytes())  # the sensors' pattern, step after step
        masks = self._masks.get(key)
        if masks is None:
            if len(self._masks) >= 256:  # (a few patterns in practice)
                self._masks.clear()
            masks = self._masks[key] = _masks(present, steps)
        return masks[0], z, r, masks[1]

    def _predict_update(self, x, P, u, z, r, m):
        xm, A = self._jac(x[:NX], u)
        return _outputs(self._kf_predict(x, xm, A, P, z, r, m))

    def _update(self, x, P, z, r, m):
        return _outputs(self._kf_update(x, x[:NX], self._eye6, P, z, r, m))

    def _apply_late(self, back: int, mask, z, r) -> tuple[float, int]:
        """Apply the slots of ``mask`` at their epoch ``hist[-back]``; re-run the steps since."""
        hist = self._hist
        j = len(hist) - back
        if j < 0 or back > self.cfg.max_delay_steps:
            self.dropped_late += int(mask.sum())
            return 0.0, 0
        ent = hist[j]
        ent.x, ent.P, nis = self._update(ent.x, ent.P, z, r, mask)
        ent.z, ent.r, ent.m = _merge(ent, z, r, mask)
        for i in range(j + 1, len(hist)):
            e, prev = hist[i], hist[i - 1]
            e.x, e.P, _ = self._predict_update(prev.x, prev.P, e.u, e.z, e.r, e.m)
        return nis, int(mask.sum())


def _error_states(cfg: EstimatorConfig, sc: SensorConfig, Ts: float):
    """Which sensor errors are states (the sensor has them and ``cfg`` estimates them),
    their :class:`Layout`, and per state ``(prior variance, decay per step, q per step)``."""
    gyro, walk = sc.gyro_bias_sigma_dps * _DEG, sc.gyro_bias_walk_dps_rt_s * _DEG
    head = sc.heading_bias_sigma_deg * _DEG
    gm_a = math.exp(-Ts / sc.gnss_bias_tau_s)      # Gauss–Markov: exact discretisation
    gm_var = sc.gnss_bias_sigma_m ** 2
    has = {"gyro": cfg.estimate_gyro_bias and sc.yaw_rate_sigma_dps is not None
           and (gyro > 0 or walk > 0),
           "scale": cfg.estimate_speed_scale and sc.speed_sigma_mps is not None
           and (sc.speed_scale_sigma > 0 or cfg.q_speed_scale > 0),
           "head": cfg.estimate_heading_bias and sc.heading_sigma_deg is not None and head > 0,
           "gnss": cfg.estimate_gnss_error and gm_var > 0}
    spec = {"gyro": [(gyro ** 2, 1.0, walk * walk * Ts)],
            "scale": [(sc.speed_scale_sigma ** 2, 1.0, cfg.q_speed_scale ** 2)],
            "head": [(head ** 2, 1.0, 0.0)],
            "gnss": [(gm_var, gm_a, gm_var * (1.0 - gm_a * gm_a))] * 2}
    idx, extras = {}, []
    for key in ("gyro", "scale", "head", "gnss"):
        idx[key] = NX + len(extras) if has[key] else -1
        extras += spec[key] if has[key] else []
    lay = Layout(NX + len(extras), idx["gyro"], idx["scale"], idx["head"], idx["gnss"])
    return lay, has, extras


def _with_constants(fn: ca.Function, constants) -> Buffered:
    """``fn`` through its own buffers with its inputs from :data:`_N_VARYING` on set to
    ``constants``: a call then passes (and copies) the varying inputs only."""
    buf = Buffered(fn)
    for dst, value in zip(buf.inputs[_N_VARYING:], constants, strict=True):
        dst[...] = value
    return buf


def _outputs(out) -> tuple[np.ndarray, np.ndarray, float]:
    """``(x⁺, P⁺, nis)`` of a filter call, copied out of its buffers."""
    xo, Po, nis = out
    return xo.copy(), Po.copy(), float(nis[0])


def _masks(present: np.ndarray, steps: np.ndarray):
    """The 0/1 mask of a reading's fresh slots and the ``(steps late, mask)`` groups of
    its late ones, oldest first (read-only: :meth:`StateEstimator._split` keeps them)."""
    cur = (present & (steps <= 0)).astype(float)
    late = []
    if (steps[present] > 0).any():
        for d in sorted(set(steps[present & (steps > 0)].tolist()), reverse=True):
            late.append((int(d), (present & (steps == d)).astype(float)))
    for mask in [cur] + [mk for _, mk in late]:
        mask.setflags(write=False)
    return cur, tuple(late)


def _merge(ent: _Entry, z, r, m):
    """The entry's readings with the slots of ``m`` replaced (for later re-runs)."""
    sel = m > 0
    return np.where(sel, z, ent.z), np.where(sel, r, ent.r), np.maximum(ent.m, m)


def _dense_jacobian(model: NominalModel) -> ca.Function:
    """``(x, u) -> (f_nom(x, u), A)``: the model's own ``f_disc_jac`` (inlined, not
    re-derived) with ``A`` dense, as :class:`~platoonmpc.codegen.Buffered`'s NumPy
    buffers need (a structurally sparse output would fill only its non-zeros)."""
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", 2)
    xn, A, _ = model.f_disc_jac(x, u)
    return ca.Function("state_ekf_model", [x, u], [xn, ca.densify(A)])


def _check_low_speed_stability(model: NominalModel) -> None:
    """Refuse a model whose one-step map amplifies perturbations below 3 m/s.

    An EKF predicting with an unstable discretisation (eq. 1 with too few RK4 sub-steps,
    vehicle/nominal.py) would multiply its covariance by up to 10⁴ per step there.
    """
    worst = 0.0
    for v in (0.0, 0.5, 1.0, 2.0, 3.0):
        for D, delta in ((-1.0, 0.0), (0.5, 0.3), (0.0, -0.5)):
            x = np.array([0.0, 0.0, 0.3, v, 0.05 * v, 0.05 * v])
            A = np.asarray(model.f_disc_jac(x, [D, delta])[1])
            worst = max(worst, float(np.max(np.abs(np.linalg.eigvals(A)))))
    if worst > _STABLE_GROWTH:
        raise ValueError(
            f"the prediction model's one-step map grows perturbations by {worst:.3g} "
            "below 3 m/s (an unstable RK4 discretisation): use more sub-steps (n_sub) or "
            "its low-speed model")


__all__ = ["EstimatorConfig", "Layout", "StateEstimator"]
