"""Does the GP still describe this car? A windowed normalised-innovation test and an
open-loop residual test (issue 10.7).

The GP residual model (eqs. 3–5) claims, for each step, a one-step prediction of the
velocities y = (v_x, v_y, ω) with covariance S (eq. 8 over one step: Σ_d^GP(z̄_0) + Σ_ν,
plus the measured state's Σ_0 propagated and that of the new measurement). On a car it
was not trained on, it can be *confidently wrong* (the outside plant of the tests, brakes
20 % weaker and tyres 30 % softer: one-step v_y errors of 0.02 m/s where the GP claims
σ ≈ 3·10⁻⁴ m/s). :class:`GpTrust` compares, at every step k, the prediction made at step
k − 1 with the measured y_k:

    ε_k = y_k − ŷ_k|k−1,     q_k = ε_kᵀ (κ² S_k)⁻¹ ε_k   (NIS),

and tests the mean of q over the last W = ``window_s`` / T_s steps against the χ² bound

    q̄ = (1/n) Σ q_k  >  χ²_{3n}(1 − α) / n      (n ≤ W steps with a prediction).

Under the GP's claim (ε_k ~ N(0, S_k), independent) n q̄ is χ² with 3n degrees of
freedom for κ = 1, so one window's test fails with probability α exactly (tested on
synthetic residuals). κ = ``sigma_factor`` ≥ 1 is a tolerance: the σ the GP claims may
be off by that factor before the test fails. On the car it was trained on the shipped GP
is conservative at cruise (median window q̄ 0.03–0.4 with κ = 1) but overconfident in
hard transients (braking from 30 m/s into the curve of ``single-braking``: windows of q̄
up to 11.6 with κ = 1, bound 4.42), so κ = 2 keeps the test quiet there (2.9); on the
outside plant q̄ reaches 17 on a straight road and 500–1300 with curves (docs/gp.md).

**Prediction.** The nominal prediction ŷ_nom is the accepted plan's node 1, less (when
the GP mean is in use) the GP rows' part λ (μ̄_0 + J̄_0 (z − z̄_0)) at the applied input:
the QP's nominal model linearised at the scheduling point (its error in the input step
is second order; a few 10⁻⁵ m/s on the runs). The GP's prediction is ŷ_gp = ŷ_nom +
μ_GP(z_k−1) and its variance Σ_d^GP(z_k−1) + Σ_ν at the step actually taken (state,
applied command, previous command), from the layer's probe column on the next call
(:meth:`GpLayer.set_probe`: one more column of the same batched products, not a second GP
evaluation). The variance matters: the scheduling point's input can differ from the
applied one by 0.1 in D when the plan is wrong, and Σ_d^GP changes by a factor 4 there.
Both predictions are known every step whatever model the controller uses. No sample
after a step whose QP failed (the fallback command is not the plan's), or where the GP
is faded (v_x below the top of the low-speed band: the GP says nothing there and the
kinematic blend's errors are not its variance's).

**Estimated state.** When the controller is handed a state *estimate* (a car with its own
sensors and state estimator, ``Context.state_cov`` = the estimator's covariance P of
``[X, Y, ψ, v_x, v_y, ω]``), the innovation carries the estimate's error twice: in the
state the prediction starts from and in the one it is compared with. S then adds
2 P_vv (P's velocity block, full 3 × 3), which stands for ``gp.initial_std``: the
estimate's error now, carried over one step by Ā's velocity block (I + T_s ∂f/∂v,
taken as I), and at the next step (its P, taken as this step's). Both approximations,
and leaving out that successive estimates' errors are correlated (which makes the
difference smaller), make S larger, the test more tolerant: with noise the test can only
see the GP's errors as far as they stand out of the estimator's. (Leave ``gp.initial_std``
at 0 with an estimator: its propagated part is in the layer's Σ_x,1 and would count
twice.) Without this, an RTK-sensed platoon distrusts the shipped GP on 589 of 600 steps
of ``plf-speed-change``, every car. With it, and RTK sensing, the estimate dominates S
(√S ≈ 0.066, 0.046 m/s for v_x, v_y against the GP's σ of 3·10⁻⁴ … 10⁻²) and the NIS test
has almost no power: on the outside car it fires on 24 of 1026 steps of ``single-lap``,
never in ``single-speed-change`` or ``single-braking``. Hence the second test:

**Drift: the open-loop residual.** A persistent model error stands out of the noise once
residuals are accumulated, because successive estimates' errors cancel in a sum of
residuals: ε_k = e_k − Φ_k−1 e_k−1 + η_k (e the estimate's error, η the GP's one-step
error, Φ_k = I + T_s ∂f/∂v the velocity block of the GP-corrected one-step map at the
step's state, the layer's Ā at node 0, ``Tightening.A_x[0]``: no second model
evaluation). A plain sum telescopes only where Φ ≈ I (v_x); for v_y and ω the lateral
modes are fast at speed (0.52 ± 0.18i per step at 22 m/s). Filtering the residuals by the
model's own velocity dynamics does telescope:

    D_k = λ Φ_k−1 D_k−1 + ε_k       (D = ε at the first sample after a gap),

the open-loop prediction error of the velocities with memory W = ``window_s`` / T_s,
λ = 1 − 1/W (λ = 1 and a restart every W steps: y_b minus the linearised model run open
loop from y_a). Substituted, D_k = e_k − (1 − λ) Σ_j λ^(k−j−1) Ψ_k←j e_j − (the start
estimate's error, propagated) + Σ_j λ^(k−j) Ψ_k←j η_j (Ψ: products of the Φs), whose
covariance under the claims is, recursively,

    C_k = P_k + U_k + G_k G_kᵀ,
    U_k = Φ_k−1 (λ² U_k−1 + (1 − λ)² P_k−1) Φ_k−1ᵀ + κ_d² Σ_ν,    U = Φ P Φᵀ + κ_d² Σ_ν at a start,
    G_k = λ Φ_k−1 G_k−1 + κ_d diag(σ_f,k),

with P the estimate's velocity covariance (``state_cov``, or Σ_0), the GP's learnt noise
Σ_ν white and its posterior σ_f = (Σ_d^GP)^½ at the probe accumulated *coherently* (G):
the GP's errors at neighbouring regressors are correlated (its posterior covariance
between them is close to σ σ'), so a GP right about its σ can be off by ≈ σ in the same
direction on every step of a window. (Summed as independent, the shipped GP's own errors
on the car it was trained on fire the test with ideal sensing.) The test fails when
T_k = D_kᵀ C_k⁻¹ D_k > χ²_3(1 − α), decided from ``min_fraction`` · W samples since the
last gap; one compiled call per step (:func:`drift_step_function`). Estimate errors are
taken as independent: a filter's are positively correlated from step to step and then
cancel more in D (tested: no more false alarms than α with ρ = 0.9). With κ_d = 1 and the
claims true T_k is χ²_3 exactly (tested on synthetic residuals with Φ's fast lateral
modes: Kolmogorov–Smirnov, false alarms 0.010 at α = 0.01 and 0.051 at 0.05 over 3000
runs; under a bias the failure rate is the non-central χ²_3 power computed
independently: 0.988/0.989, 0.771/0.774, 0.709/0.709 for v_x, v_y, ω biases).

κ_d = ``drift_sigma_factor`` = 3: in hard transients the shipped GP's coherent error on
its own plant exceeds 2 σ_f (braking from 30 m/s into the curve of ``single-braking``:
an accumulated ω error of 0.017–0.02 rad/s where 2 Σ σ_f says 0.005–0.01). Largest T_k
on the bundled plant, GP on, over ``single-lap``, ``-speed-change``, ``-braking``,
``-stop``, the platoons ``plf-speed-change``, ``-emergency-braking``, ``-stop-and-go``
(every car) and sensor seeds 1–3: 9.0 with RTK sensing (``single-braking``, seed 3),
2.9 ideal, against the bound 11.3 (with κ_d = 2 it was 18.6); on the outside car it
reaches 17–37 with RTK sensing. The GP is distrusted when either test fails, and a step
passes when neither fails and one has decided (docs/gp.md gives the closed-loop figures:
with RTK sensing the outside car is distrusted on 67 % of ``single-lap``, 39 % of
``single-speed-change``, 31 % of ``single-braking``; the bundled plant never).

**While distrusted** (``action``):

* ``"nominal"`` (default): the GP mean is off (``GpLayer.mean_enabled``: the QP's
  dynamics, the shifted tail and the friction rows use the nominal model), and the
  variance of eq. (8) is matched to the nominal model's innovations over the window,
  Σ_d ← r ⊙ Σ_d, r_j = clip(mean ε_nom,j² / S_jj, 1, ``max_inflation``) (covariance
  matching, Mehra 1972): the tightening then reflects the errors of the model in use.
  Why the nominal: a GP learnt on another car is wrong in a *direction* (issue 10: on an
  outside car it predicted 2.2 m/s² more deceleration at D = −0.7 than the car had), the
  dangerous one for the rear-end and friction rows, and a larger σ does not remove a bias
  from the plan; the nominal model is the physics the controller was designed with, and
  its error is then the one measured, not claimed. On the outside plant with
  ``"inflate"``, ``single-braking`` leaves the lane on 131 steps; with ``"nominal"`` it
  does not (docs/gp.md).
* ``"inflate"``: the GP mean is kept, r from the GP's own innovations.

A controller whose model embeds the GP mean (the full NMPC, a residual hook) cannot
switch it off: there ``"nominal"`` acts as ``"inflate"``.

The GP is trusted again once the test has passed on W consecutive steps (a whole window
of clean evidence; a single passing window inside a transient does not flip it back).
Each episode is logged once (warning on entry, info on recovery); the controller counts
the steps (``counters["gp_distrust_steps"]``, ``counters["gp_distrust_episodes"]``) and
reports each step's state (``StepResult.timings["gp_distrust"]`` 0/1, ``"gp_nis"`` q̄).

Cost per step: float arithmetic on 3-vectors and a ring buffer with running sums for the
NIS, one compiled call for the drift test: ≈ 12–13 µs per update in isolation, with or
without an estimate (before the drift test: 7.4 µs, 13.6 µs with an estimate; its 2 P_vv
is now added in unrolled floats, ≈ 5 µs less); the probe column adds ≈ 3–5 µs to the
layer. Closed loop (``single-lap``, RTK sensing, GP on, step median of three interleaved
runs each on the shared 2-core machine): 0.44–0.47 ms without the drift test, 0.45–0.51 ms
with it.
"""

from __future__ import annotations

import logging
import math

import casadi as ca
import numpy as np
from scipy.special import gammaincinv

from ..codegen import Buffered, compiled
from .settings import GpTrustSettings, MpccConfig

log = logging.getLogger(__name__)
NY = 3   # tested outputs (v_x, v_y, ω)


def chi2_quantile(p: float, dof: int) -> float:
    """χ²_dof quantile at probability ``p`` (= 2 P⁻¹(dof/2, p), regularised gamma)."""
    return 2.0 * float(gammaincinv(0.5 * dof, p))


def window_bounds(alpha: float, W: int, ny: int = NY) -> np.ndarray:
    """Bounds on the mean NIS of n = 1 … W samples of ``ny`` dof: χ²_{ny n}(1 − α)/n.

    Entry n − 1 is the bound for n samples (index by ``n - 1``).
    """
    return np.array([chi2_quantile(1.0 - alpha, ny * n) / n for n in range(1, W + 1)])


def nis(e: np.ndarray, S: np.ndarray) -> float:
    """Normalised innovation squared εᵀ S⁻¹ ε (S symmetric positive definite)."""
    return float(e @ np.linalg.solve(S, e))


def nis3(e, S) -> float:
    """:func:`nis` of a 3-vector and a 3×3 matrix (nested sequences of floats) by a
    Cholesky factor in float arithmetic (≈ 1 µs; NumPy's solve costs ≈ 5 µs); NaN if
    S is not positive definite."""
    (a, b, c), (_, d, f), (_, _, g) = S
    if not a > 0.0:
        return math.nan
    l11 = math.sqrt(a)
    l21, l31 = b / l11, c / l11
    r = d - l21 * l21
    if not r > 0.0:
        return math.nan
    l22 = math.sqrt(r)
    l32 = (f - l31 * l21) / l22
    r = g - l31 * l31 - l32 * l32
    if not r > 0.0:
        return math.nan
    w1 = e[0] / l11
    w2 = (e[1] - l21 * w1) / l22
    w3 = (e[2] - l31 * w1 - l32 * w2) / math.sqrt(r)
    return w1 * w1 + w2 * w2 + w3 * w3


class NisWindow:
    """Mean NIS over the last ``W`` steps and its χ² test (module notes).

    Each slot holds one step's NIS and the normalised squares ε_j²/S_jj of the GP's and
    the nominal prediction (for the variance matching), or nothing; running sums make a
    step O(1) (re-summed exactly once per window against drift).

    Parameters
    ----------
    W : int
        Window length [steps].
    alpha : float
        False-alarm probability of one window's test (κ = 1, Gaussian innovations).
    min_samples : int
        Fewest samples in the window for a decision.

    Attributes
    ----------
    mean : float
        Mean NIS of the window's samples (NaN while there are none).
    n : int
        Samples in the window.
    bounds : list of float
        χ²_{3n}(1 − α)/n for n = 1 … W (:func:`window_bounds`).
    """

    def __init__(self, W: int, alpha: float, min_samples: int):
        self.W, self.min_samples = int(W), max(1, int(min_samples))
        self.bounds = window_bounds(alpha, self.W).tolist()
        self._slots: list = [None] * self.W
        self._sum = [0.0] * (1 + 2 * NY)
        self._k = 0
        self.n, self.mean = 0, math.nan

    def push(self, row: tuple | None) -> bool | None:
        """Add one step (``row`` = (q, ε²/S of the GP (3), of the nominal (3)) as floats, or
        None: no sample); True if the window passes, False if it fails, None if undecided."""
        k, sums = self._k, self._sum
        old = self._slots[k]
        if old is not None:
            self.n -= 1
            for i, v in enumerate(old):
                sums[i] -= v
        if row is not None:
            self.n += 1
            for i, v in enumerate(row):
                sums[i] += v
        self._slots[k] = row
        self._k = (k + 1) % self.W
        if self._k == 0:   # exact re-sum once per window (no drift of the running sums)
            rows = [r for r in self._slots if r is not None]
            self._sum = [math.fsum(col) for col in zip(*rows)] if rows else [0.0] * len(sums)
        if self.n == 0:
            self.mean = math.nan
            return None
        self.mean = self._sum[0] / self.n
        if self.n < self.min_samples:
            return None
        return self.mean <= self.bounds[self.n - 1]

    def ratios(self, nominal: bool) -> list:
        """Mean ε_j²/S_jj over the window, of the nominal or the GP prediction (3 floats)."""
        if self.n == 0:
            return [1.0] * NY
        o = 1 + NY if nominal else 1
        return [v / self.n for v in self._sum[o:o + NY]]


def drift_step_function() -> ca.Function:
    """One step of the open-loop residual recursion (module notes, *Drift*).

    Inputs: the state ``[D (3), G (9), U (9)]`` (G, U column-major); ``[ε (3), Σ_d^GP +
    Σ_ν at the probe (3)]``; Ā_0 of the step the prediction was made at, and the state
    covariances P_{k−1}, P_k (6 × 6 each, handed in as row-major NumPy arrays, i.e.
    transposed here; Φ and P_vv are their velocity blocks); Σ_ν (3); ``[λ, κ_d, restart]``.
    Outputs: the new state and D_kᵀ C_k⁻¹ D_k.
    """
    st = ca.SX.sym("st", 21)
    D, G, U = st[:3], ca.reshape(st[3:12], 3, 3), ca.reshape(st[12:21], 3, 3)
    ev, A = ca.SX.sym("ev", 6), ca.SX.sym("A", 6, 6)
    Pp, Pn = ca.SX.sym("Pp", 6, 6), ca.SX.sym("Pn", 6, 6)
    vn, c = ca.SX.sym("vn", 3), ca.SX.sym("c", 3)
    lam, kap, restart = c[0], c[1], c[2]
    e, sd = ev[:3], ca.sqrt(ca.fmax(ev[3:] - vn, 0.0))          # the GP posterior's σ
    Phi, keep = A.T[3:6, 3:6], 1 - restart
    Pa, Pb = Pp.T[3:6, 3:6], Pn.T[3:6, 3:6]
    D1 = keep * lam * (Phi @ D) + e
    G1 = keep * lam * (Phi @ G) + kap * ca.diag(sd)
    M = keep * (lam * lam * U + (1 - lam) ** 2 * Pa) + restart * Pa
    U1 = Phi @ M @ Phi.T + kap * kap * ca.diag(vn)
    U1 = 0.5 * (U1 + U1.T)
    C = Pb + U1 + G1 @ G1.T
    T = ca.dot(D1, ca.solve(C, D1))
    return ca.Function("gp_drift_step", [st, ev, A, Pp, Pn, vn, c],
                       [ca.vertcat(D1, ca.vec(G1), ca.vec(U1)), T], {"cse": True})


class DriftTest:
    """The open-loop residual D_k of the GP's model and its χ² test (module notes, *Drift*).

    Parameters
    ----------
    W : int
        Memory [steps]: forgetting factor λ = 1 − 1/W.
    alpha : float
        False-alarm probability of one step's test (the claimed covariances, Gaussian).
    min_samples : int
        Fewest samples since the last restart for a decision.
    kappa : float
        κ_d ≥ 1: the GP's σ (persistent and white parts) may be off by this factor.
    var_nu : array (3,)
        Σ_ν, the white part of the GP's one-step variance [(m/s)², (m/s)², (rad/s)²].

    Attributes
    ----------
    stat : float
        D_kᵀ C_k⁻¹ D_k of the last sample (NaN before the first, or after a gap).
    n : int
        Samples since the last restart.
    bound : float
        χ²_3(1 − α).
    """

    def __init__(self, W: int, alpha: float, min_samples: int, kappa: float, var_nu=(0.0,) * NY):
        self.min_samples = max(1, int(min_samples))
        self.bound = chi2_quantile(1.0 - alpha, NY)
        self._fn = Buffered(compiled(drift_step_function()))
        self._st, self._ev, self._A, self._Pp, self._Pn, vn, self._c = self._fn.inputs
        vn[:] = var_nu
        self._c[:] = (1.0 - 1.0 / max(1, int(W)), float(kappa), 1.0)
        self._out, self._T = self._fn.outputs
        self.n, self.stat = 0, math.nan

    def push(self, ev, A, P_prev, P_now) -> bool | None:
        """Add one step's sample, or a gap (``ev`` None: the recursion restarts).

        ``ev`` = (ε (3), Σ_d^GP + Σ_ν at the probe (3)) as floats; ``A`` Ā_0 (6 × 6) and
        ``P_prev`` the state covariance (6 × 6) of the step the prediction was made at,
        ``P_now`` this step's. True if the test passes, False if it fails, None if undecided.
        """
        if ev is None:
            self.n, self.stat, self._c[2] = 0, math.nan, 1.0
            return None
        self._ev[:], self._A[...], self._Pp[...], self._Pn[...] = ev, A, P_prev, P_now
        self._fn._eval()
        self._st[:] = self._out
        self._c[2] = 0.0
        self.n += 1
        self.stat = T = float(self._T[0])
        if self.n < self.min_samples or not T >= 0.0:   # NaN: C not positive definite
            return None
        return T <= self.bound


class GpTrust:
    """The trust test of one controller's GP (module notes); it drives its ``GpLayer``.

    Parameters
    ----------
    cfg : MpccConfig
        ``gp.trust`` settings, T_s, the low-speed band and Σ_0 (``gp.initial_std``).
    layer : GpLayer
        The controller's uncertainty layer: its ``mean_enabled`` and ``var_scale`` are set
        here; its ``rows0``/``u0_lin`` give the plan's GP part, its probe the GP at the
        step taken.
    mean_switchable : bool
        The GP mean reaches the QP only through the layer's rows (False: it is embedded in
        the model, and ``"nominal"`` acts as ``"inflate"``).

    Attributes
    ----------
    trusted : bool
        State used by the next step's layer call.
    episodes, distrust_steps : int
        Distrust episodes entered, and steps run distrusted.
    window : NisWindow
    """

    def __init__(self, cfg: MpccConfig, layer, mean_switchable: bool):
        ts: GpTrustSettings = cfg.gp.trust
        self.settings, self.layer = ts, layer
        W = max(1, int(round(ts.window_s / cfg.Ts)))
        self.window = NisWindow(W, ts.alpha, math.ceil(ts.min_fraction * W))
        self.drift = (DriftTest(W, ts.alpha, math.ceil(ts.min_fraction * W), ts.drift_sigma_factor,
                                layer.var_nu) if ts.drift_test else None)
        self._kappa2 = ts.sigma_factor ** 2
        self._nominal = ts.action == "nominal" and mean_switchable
        self._v_full = -math.inf if cfg.low_speed is None else cfg.low_speed.v_blend[1]
        self._s0 = [float(v) ** 2 for v in cfg.gp.initial_std[3:6]]   # Σ_0 of the velocities
        self._P0 = np.diag([float(v) ** 2 for v in cfg.gp.initial_std])   # Σ_0 as a 6 × 6 P
        self.trusted, self._passes = True, 0
        self.episodes = self.distrust_steps = 0
        self._since = 0.0
        self._pred: tuple | None = None    # (ŷ_nom, S without the GP's variance, Ā_0, P)

    def update(self, t: float, y: np.ndarray, tight, plan_next: np.ndarray | None,
               u: np.ndarray, v_x: float, state_cov: np.ndarray | None = None) -> bool:
        """One step: test the measured velocities against the last prediction, set the
        layer's mode for the next step and predict the next velocities.

        Parameters
        ----------
        t : float
            Time of the step [s] (for the log).
        y : ndarray (3,)
            Measured (v_x, v_y, ω) of this step [m/s, m/s, rad/s].
        tight : Tightening
            This step's layer outcome (its ``trust_block``: the probe, Σ at node 1).
        plan_next : ndarray (3,) or None
            (v_x, v_y, ω) of the accepted plan's node 1 (the model in use's prediction of
            the next measurement); None if the step fell back (no prediction).
        u : ndarray (2,)
            The command applied now, (D, δ).
        v_x : float
            This step's measured v_x [m/s] (no prediction below the GP's band).
        state_cov : ndarray (6, 6), optional
            Covariance of this step's measured state when it is an estimate (module notes,
            *Estimated state*); None: Σ_0 of ``gp.initial_std``. Read again at the next
            call (the drift test's P_k−1): pass a fresh array, not one updated in place.

        Returns
        -------
        bool
            True if this step ran with the GP distrusted.
        """
        distrusted_now = not self.trusted
        if distrusted_now:
            self.distrust_steps += 1
        block = tight.trust_block
        # the sample of the prediction made last step: ε = y − ŷ, the GP's mean and variance
        # at the step taken are this call's probe (block[:6])
        row, pred, drift = None, self._pred, None
        P = self._P0 if state_cov is None else np.asarray(state_cov, float)
        if pred is not None:
            (n0, n1, n2), (s0, s1, s2), A_prev, P_prev = pred
            y0, y1, y2 = y.tolist()
            S = [[s0[0] + block[3], s0[1], s0[2]], [s1[0], s1[1] + block[4], s1[2]],
                 [s2[0], s2[1], s2[2] + block[5]]]
            e0, e1, e2 = y0 - n0, y1 - n1, y2 - n2                      # nominal
            g0, g1, g2 = e0 - block[0], e1 - block[1], e2 - block[2]    # GP
            q = nis3((g0, g1, g2), S) / self._kappa2
            if q == q:                                                  # not NaN
                d0, d1, d2 = S[0][0], S[1][1], S[2][2]
                row = (q, g0 * g0 / d0, g1 * g1 / d1, g2 * g2 / d2,
                       e0 * e0 / d0, e1 * e1 / d1, e2 * e2 / d2)
            if self.drift is not None:
                drift = self.drift.push((g0, g1, g2, block[3], block[4], block[5]), A_prev,
                                        P_prev, P)
        elif self.drift is not None:
            self.drift.push(None, None, None, None)
        passed = self.window.push(row)
        if drift is not None:             # distrust if either test fails
            passed = drift if passed is None else (passed and drift)
        self._predict(block, plan_next, u, v_x, tight, P)   # this step's mode, before it changes
        self._decide(t, passed)
        return distrusted_now

    def _decide(self, t: float, passed: bool | None) -> None:
        """The state machine (module notes) and the layer's mode for the next step."""
        lay = self.layer
        if self.trusted:
            if passed is not False:
                return
            self.trusted, self._passes, self._since = False, 0, t
            self.episodes += 1
            lay.mean_enabled = not self._nominal
            w, d = self.window, self.drift
            log.warning("t=%.2f s: GP distrusted: mean NIS %.3g over %d steps (χ² bound %.3g, "
                        "κ = %g), open-loop residual %.3g (bound %.3g, κ_d = %g); %s, variance "
                        "matched to the innovations", t, w.mean, w.n,
                        w.bounds[max(w.n, 1) - 1], self.settings.sigma_factor,
                        math.nan if d is None else d.stat, math.nan if d is None else d.bound,
                        self.settings.drift_sigma_factor,
                        "nominal model" if self._nominal else "GP mean kept")
        else:
            self._passes = self._passes + 1 if passed else 0
            if self._passes >= self.window.W:
                self.trusted, lay.mean_enabled = True, True
                lay.var_scale[:] = 1.0
                log.info("t=%.2f s: GP trusted again after %.1f s (a window of passing tests)",
                         t, t - self._since)
                return
        top = self.settings.max_inflation
        lay.var_scale[:] = [min(max(r, 1.0), top) for r in self.window.ratios(self._nominal)]

    def _predict(self, block: list, plan_next, u, v_x: float, tight, P) -> None:
        """The nominal prediction of the next velocities and the part of S that is not the
        GP's one-step variance; the GP is probed at the step taken (next layer call)."""
        if plan_next is None or not v_x >= self._v_full:
            self._pred = None
            return
        lay = self.layer
        y = plan_next.tolist()
        if lay.mean_enabled:   # the plan is nominal + GP mean linearised at (x̄_0, ū_0)
            r = lay.rows0.tolist()
            dD, dd = float(u[0]) - float(lay.u0_lin[0]), float(u[1]) - float(lay.u0_lin[1])
            for j in range(NY):
                y[j] -= r[j] + r[6 + 7 * j] * dD + r[7 + 7 * j] * dd
        # Σ_x,1 = Ā Σ_0 Āᵀ + diag(var_d,0): keep the measured state's part, plus Σ_0 of the
        # next measurement; the GP's variance is the probe's
        b, s0 = block[2 * NY:], self._s0
        S = ((b[0] + s0[0], b[1], b[2]), (b[3], b[4] + s0[1], b[5]), (b[6], b[7], b[8] + s0[2]))
        if P is not self._P0:   # P is an estimate's: its error now (propagated) and next time
            (a, b, c), (d, e, f), (g, h, i) = [r[3:6] for r in P[3:6].tolist()]
            (s0, s1, s2), (s3, s4, s5), (s6, s7, s8) = S
            S = ((s0 + 2.0 * a, s1 + 2.0 * b, s2 + 2.0 * c), (s3 + 2.0 * d, s4 + 2.0 * e, s5 + 2.0 * f),
                 (s6 + 2.0 * g, s7 + 2.0 * h, s8 + 2.0 * i))
        lay.set_probe(u)
        self._pred = (y, S, None if self.drift is None else tight.A_x[0], P)
