"""Typed, validated configuration of the SQP-MPCC controller (Sections III-A, III-B).

Defaults live in ``platoonmpc/configs/mpcc.json``; :func:`default_config` loads them.
Weights are those of the stage cost ``ℓ_t = ‖e‖²_Qe + ‖u‖²_R + ‖Δu‖²_S +
q_S (s − s_ref)² + ‖r‖²_Qr`` (paper, Section III-A).
"""

from __future__ import annotations

from importlib import resources
from typing import Annotated, Literal

from pydantic import Field, model_validator

from ..config import Frozen, build, load
from ..vehicle.nominal import LowSpeedModel

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
Triple = tuple[NonNeg, NonNeg, NonNeg]


class Weights(Frozen):
    """Stage-cost weights (units make each term dimensionless per second of cost)."""

    q_c: NonNeg = Field(description="contouring error weight [1/m²]")
    q_l: NonNeg = Field(description="lag error weight [1/m²]")
    q_s: NonNeg = Field(description="cooperative progress weight q_S [1/m²]")
    q_omega: NonNeg = Field(description="yaw-rate regularisation [s²/rad²]")
    q_phi: NonNeg = Field(description="heading-error regularisation [1/rad²]")
    R: Triple = Field(description="input weights on (D, δ, v_θ)")
    S: tuple[Pos, Pos, Pos] = Field(description="increment weights on (ΔD, Δδ, Δv_θ), > 0")
    terminal_factor: Annotated[float, Field(ge=1, le=1e4)] = Field(
        description="amplification of the tracking weights at the last stage")


class Limits(Frozen):
    """Boxes (III-B.1), friction (III-B.4) and safety parameters (III-B.2/3)."""

    v_x: tuple[float, float] = Field(description="state box on v_x [m/s], hard at every node "
                                     "(shipped: −0.5 … 60: below 0 by what the linearised model "
                                     "at rest can predict of rolling back; a hard 0 made the "
                                     "QP infeasible for cars stopped under a brake)")
    v_theta_max: Annotated[float, Field(gt=0, le=100)] = Field(description="v̄_θ [m/s]")
    dv_theta_max: Pos = Field(description="|Δv_θ| per step [m/s]")
    mu: Annotated[float, Field(gt=0, le=2)] = Field(description="friction coefficient")
    friction_facets: Annotated[int, Field(ge=8, le=64)] = Field(
        description="facets of the inscribed friction polygon")
    body_margin_m: NonNeg = Field(description="lane slab tightening for the car body [m]")
    d_safe_m: NonNeg = Field(description="rear-end safety gap d_safe (centre to centre) [m]")
    beta: NonNeg = Field(description="β = Φ⁻¹(p_coll) of the rear-end chance constraint")
    sigma_s_max_m: Annotated[float, Field(gt=0, le=100)] = Field(
        5.0, description="cap on σ_s,ego and σ_s,front in the rear-end margin (non-finite "
        "values count as the cap) [m]")


class SoftPenalty(Frozen):
    """Exact-penalty slack weights (scaled units): ρ1 σ + ½ ρ2 σ²."""

    lane: tuple[Pos, Pos]
    friction: tuple[Pos, Pos]
    rear: tuple[Pos, Pos]


class Scaling(Frozen):
    """Diagonal scalings T_x, T_u, T_Δu of the QP variables (Section III-A)."""

    T_x: tuple[Pos, Pos, Pos, Pos, Pos, Pos, Pos]
    T_u: tuple[Pos, Pos, Pos]
    T_du: tuple[Pos, Pos, Pos]


class QpSettings(Frozen):
    """Choice and tolerances of the QP back-end."""

    backend: str = Field("daqp", description="QP back-end: daqp (condensed, default), hpipm "
                         "(sparse), osqp (condensed), clarabel (reference)")
    tol: Annotated[float, Field(gt=0, le=1e-2)] = 1e-6
    max_iter: Annotated[int, Field(ge=5, le=1000)] = 200


class GpTrustSettings(Frozen):
    """Trust test of the GP's one-step predictions (:mod:`platoonmpc.mpc.gp_trust`).

    Each step the GP-corrected prediction of (v_x, v_y, ω) made at the previous step is
    compared with the measured state: ε_kᵀ (κ² S_k)⁻¹ ε_k (NIS, with S_k the one-step
    covariance of eq. (8): Σ_d^GP + Σ_ν, plus Σ_0 or the estimate's 2 P_vv) is averaged
    over the last ``window_s`` and tested against the χ² bound of level ``alpha``. With
    ``drift_test`` the residuals are also filtered by the GP-corrected velocity dynamics
    (the open-loop residual D_k, memory ``window_s``) and D_kᵀ C_k⁻¹ D_k tested against
    χ²_3(1 − ``alpha``), the GP's posterior σ counted as a persistent error scaled by
    ``drift_sigma_factor``: with noisy self-sensing the per-step NIS cannot see a
    persistent model error, the open-loop residual can (RTK sensing, outside car: 67 / 39 /
    31 % of the steps of single-lap / -speed-change / -braking distrusted, against 2 / 0 /
    0 % by the NIS alone; none on the bundled plant). While either fails the GP is
    distrusted (``action``), until both have passed for a whole window again.
    """

    enabled: bool = Field(True, description="run the test (with the GP on)")
    window_s: Annotated[float, Field(gt=0, le=60)] = Field(
        2.0, description="averaging window of the NIS [s]")
    alpha: Annotated[float, Field(gt=0, lt=0.5)] = Field(
        0.01, description="false-alarm probability of one window's χ² test")
    sigma_factor: Annotated[float, Field(ge=1, le=100)] = Field(
        2.0, description="κ: how far the GP's σ may be off before it is distrusted "
        "(innovations tested against κ² S; 1 = the plain χ² test)")
    min_fraction: Annotated[float, Field(gt=0, le=1)] = Field(
        0.5, description="fraction of the window's steps with a prediction needed for a "
        "decision (steps after a failed QP or below the GP's speed band carry none)")
    action: Literal["nominal", "inflate"] = Field(
        "nominal", description='while distrusted: "nominal" = GP mean off (nominal model '
        'in the dynamics and friction rows), variance matched to the nominal model\'s '
        'innovations; "inflate" = GP mean kept, variance matched to its own innovations')
    max_inflation: Annotated[float, Field(ge=1, le=1e8)] = Field(
        1e4, description="cap on the variance factor of the matching (per output)")
    drift_test: bool = Field(
        True, description="also test the open-loop residual (the one-step residuals "
        "filtered by the GP-corrected velocity dynamics with memory window_s): a persistent "
        "model error that the per-step NIS does not see under sensing noise")
    drift_sigma_factor: Annotated[float, Field(ge=1, le=100)] = Field(
        3.0, description="κ_d: how far the GP's σ may be off in the open-loop residual "
        "(its posterior σ accumulated as a persistent error, Σ_ν as white noise)")


class GpSettings(Frozen):
    """GP residual model in the controller (eqs. 3–8, 13; see :mod:`platoonmpc.mpc.gp_layer`).

    With ``enabled`` false nothing here is used and the controller is the nominal one.
    The rear-end chance constraint uses ``limits.beta`` = Φ⁻¹(p_coll) for its σ_Δs term.
    """

    enabled: bool = Field(False, description="GP mean in the dynamics + covariance tightening")
    model: str = Field("default", description='model file (.npz) or "default" (shipped)')
    beta_lane: NonNeg = Field(1.645, description="β_lane of the lane margin β_lane σ_n")
    delta_lat_max_m: NonNeg = Field(0.5, description="cap Δ_lat^max of the lane margin [m]")
    process_noise_std: tuple[NonNeg, NonNeg, NonNeg] | Literal["gp"] = Field(
        "gp", description='Σ_ν^½ on (v_x, v_y, ω) per step, or "gp": the learnt noise')
    initial_std: tuple[NonNeg, NonNeg, NonNeg, NonNeg, NonNeg, NonNeg] = Field(
        (0.0,) * 6, description="Σ_0^½ of the measured [X, Y, ψ, v_x, v_y, ω]")
    lqr_q: tuple[NonNeg, NonNeg, NonNeg, NonNeg, NonNeg] = Field(
        (1.0, 5.0, 1.0, 0.1, 0.1), description="LQR state weights on (X = Y, ψ, v_x, v_y, ω)")
    lqr_r: tuple[Pos, Pos] = Field((1.0, 10.0), description="LQR input weights on (D, δ)")
    lqr_speeds_mps: tuple[Pos, ...] = Field(
        (3.0, 6.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0),
        description="cruise speeds of the LQR designs the gain is interpolated between")
    min_denominator: Annotated[float, Field(gt=0, le=1)] = Field(
        0.5, description="clamp of 1 − κ e_c in eq. (13)")
    sigma_max: tuple[Pos, Pos, Pos, Pos, Pos, Pos] = Field(
        (2.0, 2.0, 0.3, 3.0, 1.0, 0.5),
        description="caps on the predicted σ of [X, Y, ψ, v_x, v_y, ω] (m, m, rad, m/s, m/s, "
        "rad/s): eq. (8) saturates there at every stage, and each capped entry is counted")

    beta_friction: NonNeg = Field(
        1.645, description="β of the friction rows' margin β σ_ax,t (III-B.4 with the GP)")
    friction_margin_max_mps2: Annotated[float, Field(ge=0, le=5)] = Field(
        3.0, description="cap on the friction rows' margin [m/s²]")
    trust: GpTrustSettings = GpTrustSettings()

    @model_validator(mode="after")
    def _check(self) -> "GpSettings":
        for i, (s0, cap) in enumerate(zip(self.initial_std, self.sigma_max)):
            if s0 > cap:
                raise ValueError(f"initial_std[{i}] ({s0}) exceeds sigma_max[{i}] ({cap})")
        return self


class NmpcSettings(Frozen):
    """Full-NMPC baseline (``kind = "nmpc"``, :mod:`platoonmpc.mpc.nmpc`): NLP solver choice.

    ``options`` go verbatim to the CasADi ``nlpsol`` plugin ``solver``.
    """

    solver: str = Field("ipopt", description="CasADi nlpsol plugin")
    options: dict[str, str | int | float | bool] = Field(
        default_factory=lambda: {"tol": 1e-8, "max_iter": 300, "print_level": 0, "sb": "yes"},
        description="options of the nlpsol plugin")
    path_spacing_m: Annotated[float, Field(gt=0, le=5)] = Field(
        0.5, description="knot spacing of the B-spline reference x(s), y(s), Φ(s), κ(s) [m]")


class MpccConfig(Frozen):
    """Everything the SQP-MPCC controller of one car needs besides the car and road."""

    Ts: Annotated[float, Field(gt=0, le=1)] = Field(description="sampling time T_s [s]")
    N: Annotated[int, Field(ge=2, le=200)] = Field(description="prediction horizon N_p")
    n_sub: Annotated[int, Field(ge=1, le=20)] = Field(description="RK4 sub-steps per T_s")
    sqp_passes: Annotated[int, Field(ge=1, le=20)] = Field(description="QPs per control step")
    weights: Weights
    limits: Limits
    soft: SoftPenalty
    scaling: Scaling
    qp: QpSettings
    brake_D: Annotated[float, Field(ge=-1, le=0)] = Field(
        description="D of the safe braking command when the fallback plan is exhausted")
    gp: GpSettings = GpSettings()
    kind: Literal["rti", "nmpc"] = Field(
        "rti", description="controller: rti (SQP/RTI with QPs) or nmpc (NLP solved to convergence)")
    nmpc: NmpcSettings = NmpcSettings()
    low_speed: LowSpeedModel | None = Field(
        LowSpeedModel(), description="low-speed tyre slip and standstill traction of the "
        "prediction model (vehicle/nominal.py); null = eq. (1) alone (RK4 unstable below "
        "≈ 4.5 m/s with T_s/n_sub = 0.05 s)")
    replan_after: Annotated[int, Field(ge=1, le=200)] = Field(
        3, description="after this many failed steps in a row (and each further as many) the "
        "plan is re-initialised from the measured state (counted as plan_resets)")
    blas_threads: Annotated[int, Field(ge=1, le=256)] | None = Field(
        1, description="BLAS threads while the simulator's loop runs (platoonmpc.threads."
        "blas_threads; restored after): a real-time step must not wait for BLAS worker "
        "threads on a busy machine; null leaves them as they are")

    @model_validator(mode="after")
    def _check(self) -> "MpccConfig":
        if self.gp.trust.window_s < self.Ts:
            raise ValueError(f"gp.trust.window_s ({self.gp.trust.window_s}) is shorter than "
                             f"one step (Ts = {self.Ts})")
        return self


def default_config(**changes) -> MpccConfig:
    """The bundled defaults (``configs/mpcc.json``), optionally with nested changes."""
    path = resources.files("platoonmpc") / "configs" / "mpcc.json"
    cfg = load(MpccConfig, str(path))
    return cfg.replace(**changes) if changes else cfg


__all__ = ["MpccConfig", "Weights", "Limits", "SoftPenalty", "Scaling", "QpSettings",
           "GpSettings", "GpTrustSettings", "NmpcSettings", "LowSpeedModel", "default_config", "build"]
