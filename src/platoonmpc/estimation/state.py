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

These σ describe the model's mismatch, not a closed loop's tuning: the weave that
``plf-emergency-braking`` had with sensing and the GP off (issue 10) was the controller's
own lateral loop, unstable at 30 m/s with that scenario's q_c = 80 and the default
steering-rate weight against the plant's 0.1 s steering lag, which eq. (1) does not have (a 5 mrad heading error injected once into the
true state fed back grows ×1.5 per second; without the lag it decays ×0.15 per second;
with ideal sensing a 2 cm initial offset puts the platoon off the road). The estimate's
noise only started it; a smaller q_accel_y/ω (0.3/0.2) started it later (sensor seed 2
still left the lane). The braking scenarios now weight the steering rate 16×, which
damps it (tests/sim/test_lateral_loop.py).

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
updates since (there ``R``'s speed-scale term, for a scale that is not a state, takes the
re-run's v̂_x). With one step of latency that is one prediction-free update per fix, in
the same call as the step's prediction (Cost). Older readings are dropped and counted.

Cost: a step is one compiled CasADi function (:mod:`platoonmpc.codegen`, through NumPy
buffers) with the model's ``f_disc_jac`` inlined: the slots one step late update the
previous posterior at their epoch, the prediction starts from that posterior and the
fresh slots update it, in one call; absent slots (NaN) are masked inside, and a reading's
pattern of slots (present, how late) is worked out once per pattern. Readings later than
one step, and updates without a prediction, take one more call per epoch updated or
re-run. Measured with the default sensors on a dual-track drive (2000 steps, best of 3,
interleaved on a shared 2-core machine): ≈ 13 µs median per step, where three calls
(Jacobian; late update; prediction and update) and NumPy work on the reading took 24 µs
(tests/estimation/test_state_estimator.py::test_step_is_cheap prints it).
"""

from __future__ import annotations

import math
from collections import deque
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
    """One step of the history: posterior, the input that led to it, its readings (a
    list of ``(z, s, mask)``: the values, σ and 0/1 mask of the slots of one reading that
    belong to this epoch; a late fix adds one)."""

    __slots__ = ("x", "P", "u", "reads")

    def __init__(self, x, P, u, reads):
        self.x, self.P, self.u, self.reads = x, P, u, reads


class _Pattern(NamedTuple):
    """What a reading's pattern of slots (present, fresh, how late) means for the filter
    (:meth:`StateEstimator._pattern`): the 0/1 mask of the fresh slots and its dof; the
    ``(steps late, mask, dof)`` groups of the late ones, oldest first; the mask of the
    slots exactly one step late (zeros if none); whether only such late slots exist (the
    one-call path); whether a present slot lacks its σ."""

    cur: np.ndarray
    dof_cur: int
    late: tuple
    late1: np.ndarray
    one_call: bool
    fill_sigma: bool


_N_VARYING = 7
"""The filter function's inputs that change from call to call (the first ones)."""


def _function_key(lay: Layout, model: NominalModel):
    """Cache key of :func:`_filter_function` (None: the model is not hashable)."""
    key = (lay, type(model), model.params, model.Ts, model.n_sub,
           getattr(model, "low_speed", None))
    try:
        hash(key)
    except TypeError:
        return None
    return key


_FUNCTIONS: dict = {}
"""Compiled filter functions by :func:`_function_key` (code, not state: each estimator
calls them through its own buffers)."""


def _filter_function(lay: Layout, model: NominalModel) -> ca.Function:
    """The whole filter step as one compiled function (module notes, "Cost").

    Inputs ``(x, P, u, z, s, ml, m, Ts, qw, qwl, qa, a, vlow, vfloor, rx, rk, pred)``: the
    previous posterior and the input held since; one reading's values ``z`` and σ ``s``
    (NaN where absent: only the masked slots are read) with the 0/1 masks ``ml`` of its
    slots one step old and ``m`` of its fresh ones; then what is constant from step to
    step (:data:`_N_VARYING`: the buffers keep it): the step; the disturbance variances
    (base, extra at standstill), the additive diagonal ``Q_a``, the error states' decay
    ``a`` (n; the first six unused); the standstill ramp's speed; the v_x floor; the
    variance added to each reading's σ² for an error that is not a state (``rx``) and
    ``rk`` × v_x² for the speed scale; ``pred`` = 1 to predict over ``Ts``, 0 for an
    update alone (no time passes: ``F = I``, no process noise).

    In order: the ``ml`` slots update ``(x, P)`` at their epoch (→ ``xe, Pe``), the
    prediction by the model's own ``f_disc_jac`` (inlined, not re-derived), the ``m``
    slots update it (→ ``xo, Po``); each update ends with the v_x floor's projection.
    Outputs ``(xe, Pe, xo, Po, nis_l, nis_m)``.
    """
    key = _function_key(lay, model)
    fn = _FUNCTIONS.get(key) if key is not None else None
    if fn is not None:
        return fn
    n, ib, ik, ih, ig = lay
    x, P, u = ca.SX.sym("x", n), ca.SX.sym("P", n, n), ca.SX.sym("u", 2)
    z, s, ml, m = (ca.SX.sym("z", NX), ca.SX.sym("s", NX), ca.SX.sym("ml", NX),
                   ca.SX.sym("m", NX))
    Ts, vlow, vfloor = ca.SX.sym("Ts"), ca.SX.sym("vlow"), ca.SX.sym("vfloor")
    qw, qwl, qa, a = (ca.SX.sym("qw", 3), ca.SX.sym("qwl", 3), ca.SX.sym("qa", n),
                      ca.SX.sym("a", n))
    rx, rk, pred = ca.SX.sym("rx", NX), ca.SX.sym("rk"), ca.SX.sym("pred")
    eye = ca.SX.eye(n)

    # the reading: absent slots (NaN) never reach the arithmetic (if_else is a select)
    present = ml + m
    zc = ca.if_else(present > 0, z, 0.0)
    vx2 = x[3] * x[3]
    r = []
    for j in range(NX):
        rj = s[j] * s[j] + rx[j] + (rk * vx2 if j in (3, 4) else 0.0)
        r.append(ca.if_else(present[j] > 0, ca.fmax(rj, _R_FLOOR), 1.0))

    xs = ca.SX.sym("xs", n)

    def err(i):
        return xs[i] if i >= 0 else 0.0
    scale = 1.0 + err(ik)
    hs = [xs[0] + err(ig), xs[1] + err(ig + 1 if ig >= 0 else -1), xs[2] + err(ih),
          scale * xs[3], scale * xs[4], xs[5] + err(ib)]
    hfun = [ca.Function(f"h{j}", [xs], [hj, ca.jacobian(hj, xs)]) for j, hj in enumerate(hs)]

    def updates(xo, Po, mask):
        """The scalar updates of the slots in ``mask`` (Joseph form), then the v_x floor:
        the mean moved onto v_x = floor along P's column (mean-only projection)."""
        nis = 0.0
        for j in range(NX):
            hv, H = hfun[j](xo)
            nu = ca.if_else(mask[j] > 0, zc[j] - hv, 0.0)
            if j == 2:   # heading: the innovation on the circle
                nu = ca.atan2(ca.sin(nu), ca.cos(nu))
            PHt = Po @ H.T
            S = H @ PHt + r[j]
            K = mask[j] * PHt / S
            xo = xo + K * nu
            IKH = eye - K @ H
            Po = IKH @ Po @ IKH.T + r[j] * (K @ K.T)
            nis = nis + mask[j] * nu * nu / S
        Po = 0.5 * (Po + Po.T)
        viol = xo[3] - vfloor
        xo = ca.if_else(viol < 0, xo - Po[:, 3] * (viol / Po[3, 3]), xo)
        return xo, Po, nis

    xe, Pe, nis_l = updates(x, P, ml)
    # prediction over Ts from the epoch's posterior (module notes: model, process noise)
    fx, A = model.f_disc_jac(xe[:NX], u)[:2]
    go = pred > 0
    F = ca.SX.eye(n)
    F[:NX, :NX] = ca.if_else(go, A, ca.SX.eye(NX))
    xp = ca.if_else(go, fx, xe[:NX])
    if n > NX:
        for i in range(NX, n):
            F[i, i] = ca.if_else(go, a[i], 1.0)
        xp = ca.vertcat(xp, F[NX:, NX:] @ xe[NX:])
    tt = ca.fmin(ca.fmax(xp[3] / vlow, 0.0), 1.0)
    standstill = 1.0 - tt * tt * (3.0 - 2.0 * tt)     # 1 at rest, 0 from vlow on (C¹)
    E = ca.SX.zeros(n, 3)
    E[3, 0] = E[4, 1] = E[5, 2] = 1.0
    G = 0.5 * Ts * (eye + F) @ E                       # ∫Φ ds E by the trapezoid rule
    Q = G @ ca.diag(qw + standstill * qwl) @ G.T + ca.diag(qa)
    Pp = F @ Pe @ F.T + pred * Q
    Pp = 0.5 * (Pp + Pp.T)
    xo, Po, nis_m = updates(xp, Pp, m)
    name = f"state_ekf_{n}_" + "_".join(str(i + 1) for i in lay[1:])   # 0: not a state
    fn = ca.Function(name, [x, P, u, z, s, ml, m, Ts, qw, qwl, qa, a, vlow, vfloor, rx, rk,
                            pred],
                     [ca.densify(xe), ca.densify(Pe), ca.densify(xo), ca.densify(Po),
                      nis_l, nis_m])
    fn = compiled(fn)
    if key is not None:
        _FUNCTIONS[key] = fn
    return fn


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
        qw = np.array([cfg.q_accel_x_mps2, cfg.q_accel_y_mps2, cfg.q_yaw_accel_radps2]) ** 2
        qwl = np.array([cfg.q_low_accel_x_mps2, cfg.q_low_accel_y_mps2,
                        cfg.q_low_yaw_accel_radps2]) ** 2
        qa = np.array([cfg.q_pos_m ** 2, cfg.q_pos_m ** 2, cfg.q_heading_rad ** 2,
                       0.0, 0.0, 0.0] + [e[2] for e in extras])
        decay = np.array([1.0] * NX + [e[1] for e in extras])
        vfloor = _NO_FLOOR if cfg.vx_floor_mps is None else float(cfg.vx_floor_mps)
        # an error that is not a state joins R as white noise: its variance
        r_extra = np.array([0.0 if has["gnss"] else sc.gnss_bias_sigma_m ** 2] * 2
                           + [0.0 if has["head"] else head ** 2, 0.0, 0.0,
                              0.0 if has["gyro"] else gyro ** 2])   # turn-on part
        r_scale = 0.0 if has["scale"] else sc.speed_scale_sigma ** 2  # × v_x²
        self._sigma_cfg = np.nan_to_num(np.array(sc.white_sigma()))
        self._zeros6, self._ones6, self._u0 = np.zeros(NX), np.ones(NX), np.zeros(2)
        # the filter through two sets of buffers, their constant inputs filled once: a
        # prediction (with the updates around it), and an update alone (no time passes)
        fn = _filter_function(lay, model)
        self._kf_step = _with_constants(fn, (
            self.Ts, qw, qwl, qa, decay, cfg.low_speed_mps, vfloor, r_extra, r_scale, 1.0))
        self._kf_update = _with_constants(fn, (
            self.Ts, qw, qwl, qa, decay, cfg.low_speed_mps, vfloor, r_extra, r_scale, 0.0))
        self._patterns: dict = {}  # a reading's slot pattern -> its _Pattern
        self._key_scale = np.r_[np.full(NX, 1.0 / self.Ts), np.zeros(2 * NX)]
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
        self._hist.append(_Entry(x, P, None, []))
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
            pat, z, s = _NO_READING, self._zeros6, self._ones6
        else:
            if abs(measurement.t - t_new) > 1e-6:
                raise ValueError(f"measurement at t = {measurement.t!r} s, expected "
                                 f"{t_new!r} s (one Ts = {self.Ts} s per step)")
            pat, z, s = self._pattern(measurement)
        hist = self._hist
        last = hist[-1]
        if predict:
            u = np.array(u_applied, dtype=float).reshape(2)
        if predict and pat.one_call and self.cfg.max_delay_steps >= 1:
            # the usual step: the fix one step old at its epoch, the prediction, the fresh
            # readings, in one call
            xe, Pe, xo, Po, nis_l, nis_m = self._kf_step(last.x, last.P, u, z, s,
                                                          pat.late1, pat.cur)
            nis = float(nis_m[0])
            if pat.late:
                last.x, last.P = xe.copy(), Pe.copy()
                last.reads.append((z, s, pat.late1))
                nis += float(nis_l[0])
            hist.append(_Entry(xo.copy(), Po.copy(), u, [(z, s, pat.cur)]))
            dof = pat.dof_cur + (pat.late[0][2] if pat.late else 0)
        else:
            nis, dof = 0.0, 0
            for d, mask, dof_d in pat.late:      # oldest first, at their epochs
                nis_d, used = self._apply_late(d + (not predict), mask, dof_d, z, s)
                nis, dof = nis + nis_d, dof + used
            last = hist[-1]
            if predict:
                _, _, xo, Po, _, nis_m = self._kf_step(last.x, last.P, u, z, s,
                                                       self._zeros6, pat.cur)
                hist.append(_Entry(xo.copy(), Po.copy(), u, [(z, s, pat.cur)]))
            elif pat.dof_cur:
                _, _, xo, Po, _, nis_m = self._kf_update(last.x, last.P, self._u0, z, s,
                                                         self._zeros6, pat.cur)
                last.x, last.P = xo.copy(), Po.copy()
                last.reads.append((z, s, pat.cur))
            if pat.dof_cur:
                nis, dof = nis + float(nis_m[0]), dof + pat.dof_cur
        self.t_ = t_new
        self.nis_, self.nis_dof_ = (nis, dof) if dof else (math.nan, 0)
        return hist[-1].x[:NX].copy()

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
    def _pattern(self, meas: Measurement):
        """The reading's :class:`_Pattern` (cached: the sensors repeat a few patterns),
        its values and σ (copies; σ filled from the configuration where absent)."""
        # ages in whole steps, values and σ to 0, NaN kept (absent), −0 made +0: the key
        w = np.concatenate((meas.age_s, meas.values, meas.sigma))
        np.multiply(w, self._key_scale, out=w)
        np.rint(w, out=w)
        w += 0.0
        key = w.tobytes()
        pat = self._patterns.get(key)
        if pat is None:
            if len(self._patterns) >= 256:  # (a few patterns in practice)
                self._patterns.clear()
            # a slot without a value or without an age is not a reading
            pat = self._patterns[key] = _pattern_of(w[:NX] + w[NX:2 * NX],
                                                    np.isnan(w[2 * NX:]))
        s = meas.sigma.copy()
        if pat.fill_sigma:
            s = np.where(np.isnan(s), self._sigma_cfg, s)
        return pat, meas.values.copy(), s

    def _apply_late(self, back: int, mask, dof: int, z, s) -> tuple[float, int]:
        """Apply the slots of ``mask`` at their epoch ``hist[-back]``; re-run the steps
        since. Returns the NIS and the dof applied (0 when the epoch is too old)."""
        hist = self._hist
        j = len(hist) - back
        if j < 0 or back > self.cfg.max_delay_steps:
            self.dropped_late += dof
            return 0.0, 0
        ent = hist[j]
        _, _, xo, Po, _, nis = self._kf_update(ent.x, ent.P, self._u0, z, s, self._zeros6,
                                               mask)
        ent.x, ent.P = xo.copy(), Po.copy()
        ent.reads.append((z, s, mask))
        nis = float(nis[0])
        for i in range(j + 1, len(hist)):
            e, prev = hist[i], hist[i - 1]
            ze, se, me = _merged(e.reads)
            xo, Po = self._kf_step(prev.x, prev.P, e.u, ze, se, self._zeros6, me)[2:4]
            e.x, e.P = xo.copy(), Po.copy()
        return nis, dof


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


def _pattern_of(steps: np.ndarray, no_sigma: np.ndarray) -> _Pattern:
    """The :class:`_Pattern` of a reading whose slots are ``steps`` old (NaN: absent);
    its masks are read-only (:meth:`StateEstimator._pattern` keeps them)."""
    present = steps == steps
    cur = (present & (steps <= 0)).astype(float)
    late = []
    if (steps[present] > 0).any():
        for d in sorted(set(steps[present & (steps > 0)].tolist()), reverse=True):
            mask = (present & (steps == d)).astype(float)
            late.append((int(d), mask, int(mask.sum())))
    late1 = late[0][1] if len(late) == 1 and late[0][0] == 1 else np.zeros(NX)
    for mask in [cur, late1] + [mk for _, mk, _ in late]:
        mask.setflags(write=False)
    return _Pattern(cur, int(cur.sum()), tuple(late), late1,
                    not late or (len(late) == 1 and late[0][0] == 1),
                    bool((present & no_sigma).any()))


_NO_READING = _pattern_of(np.full(NX, np.nan), np.zeros(NX, dtype=bool))


def _merged(reads):
    """One epoch's readings ``(z, s, mask)`` merged slot by slot (for a re-run)."""
    z, s, m = reads[0]
    if len(reads) > 1:
        z, s, m = z.copy(), s.copy(), m.copy()
        for zr, sr, mr in reads[1:]:
            sel = mr > 0
            z[sel], s[sel], m[sel] = zr[sel], sr[sel], 1.0
    return z, s, m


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
