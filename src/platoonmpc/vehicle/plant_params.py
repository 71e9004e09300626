"""Parameters of the plant (the "real" car) and of its noise, with their sources.

The plant stands in for the paper's Vehicle Body 3DOF block (Section II): a dual-track
body with load transfer, Pacejka tires, aerodynamic drag, rolling resistance and lagged
actuators. Its defaults are the paper's car (``PAPER_CAR``: m = 1300 kg, L = 2.8 m) and are
*calibrated* so that at small slip and gentle inputs the plant agrees with the nominal
model (eq. 1): each tire's cornering stiffness at its static load is half the nominal
axle stiffness, the drive map has the nominal slope at small D, rolling resistance and
drag are the nominal C_roll and C_d. The values and their sources:

* CoG height 0.55 m, track 1.55 m: mid-size saloon (Gillespie, *Fundamentals of Vehicle
  Dynamics*, 1992, Ch. 2/5; Rajamani, *Vehicle Dynamics and Control*, 2012, Table 2.1
  lists h ≈ 0.5–0.6 m for passenger cars); 55 % of the roll stiffness at the front axle
  (front anti-roll bar, the usual understeer-at-the-limit set-up).
* Pacejka magic formula, lateral: shape factor C = 1.3, curvature E = −1.0, peak
  friction μ = 1.0 at the reference load on dry asphalt, degressive load sensitivity
  p_Dy2 = −0.1 (Pacejka, *Tire and Vehicle Dynamics*, 3rd ed., 2012, Sec. 4.3: C ≈ 1.3
  for side force; the MF-Tyre example tyre of its Appendix 3, 205/60R15, has
  K_yα/F_z0 ≈ 15 /rad and a cornering-stiffness load peak p_Ky2 ≈ 1.7, which we keep).
* ABS: a front wheel's longitudinal force uses at most 95 % of its friction ellipse;
  EBD/TCS keep a rear wheel's at 80 %, so that the rear axle keeps 60 % of its lateral
  grip under full braking or full drive (yaw stability: without it a full brake in a
  curve saturates the unloaded rear axle and the car oversteers).
* Drive on the rear axle: the nominal motor law (C_m1 − C_m2 v) D, capped by a 100 kW
  power limit (a 1.3 t saloon of 100 kW, ≈ 77 W/kg).
* Brakes: progressive pedal map, slope 8.8 kN at small |D| (the nominal gain
  C_m1 − C_m2 v at 20 m/s), 15 kN at |D| = 1 (≈ 1.2 g, enough to reach the friction
  limit), 65 % on the front axle (fixed brake balance of a front-engine car).
* Rolling resistance f_r = 0.012, ρ = 1.225 kg/m³, c_D = 0.30, A_f = 2.2 m² (as in
  :mod:`platoonmpc.vehicle.params`).
* Crosswind: side-force slope dC_S/dβ = 3.0 /rad and a centre of pressure 0.93 m ahead of
  the CoG, the defaults of the block the plant stands in for (MathWorks Vehicle Body 3DOF:
  C_s = 0…0.9 and C_ym = 0…0.3 over β_w = 0…0.3 rad, C_ym referred to the wheelbase, so
  x_cp = L · 0.3/0.9 = 0.93 m for L = 2.8 m). A centre of pressure ahead of the CoG is
  the usual case for passenger cars (Hucho, *Aerodynamics of Road Vehicles*, 4th ed.,
  SAE, 1998): a crosswind turns the car's nose away from the wind.
* Actuators: steering lag 0.1 s with a 1 rad/s rate limit at the road wheel (electric
  power steering), drive/brake lag 0.15 s (torque build-up, brake pressure), steering
  stop 0.55 rad.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from ..config import Frozen, build
from .params import G, VehicleParams

NonNeg = Annotated[float, Field(ge=0.0, le=1e3)]


class TireParams(Frozen):
    """Pacejka magic-formula tire (lateral) of one axle; longitudinal by friction ellipse.

    The reference load F_z0 of the formulas is the tire's static load (computed from the
    body in :class:`PlantParams`), so ``cornering_stiffness`` is the value at that load.
    """

    cornering_stiffness: float = Field(
        5.0e4, gt=1e3, le=5e5, description="K_y at the static load, per tire [N/rad]")
    mu: float = Field(1.0, gt=0.05, le=2.0, description="peak friction at F_z0 [-]")
    mu_load_sens: float = Field(
        -0.1, ge=-0.5, le=0.2, description="p_Dy2: mu(F_z) = mu (1 + p_Dy2 dfz) [-]")
    C: float = Field(1.3, ge=1.0, le=2.5, description="magic-formula shape factor [-]")
    E: float = Field(-1.0, ge=-5.0, lt=1.0, description="magic-formula curvature [-]")
    ky_peak_load: float = Field(
        1.7, ge=0.8, le=5.0, description="p_Ky2: load (per F_z0) of peak K_y [-]")


class PlantParams(Frozen):
    """Physics of the dual-track plant (SI units: m, kg, s, N, rad, W).

    Defaults: the paper's car, calibrated to :data:`~platoonmpc.vehicle.PAPER_CAR`;
    :meth:`matching` calibrates to any :class:`VehicleParams`.
    """

    m: float = Field(1300.0, gt=100, le=40000, description="mass [kg]")
    Iz: float = Field(2535.0, gt=10, le=1e6, description="yaw inertia [kg m^2]")
    lf: float = Field(1.3, gt=0, le=10, description="CoG to front axle [m]")
    lr: float = Field(1.5, gt=0, le=10, description="CoG to rear axle [m]")
    h_cg: float = Field(0.55, ge=0, le=3, description="CoG height [m]")
    track: float = Field(1.55, gt=0.5, le=3, description="track width [m]")
    roll_share_front: float = Field(
        0.55, ge=0.2, le=0.8, description="front share of the lateral load transfer [-]")
    load_tau: float = Field(
        0.05, ge=0.01, le=1.0, description="lag of the load transfer (pitch/roll) [s]")
    front: TireParams = TireParams(cornering_stiffness=5.0e4)
    rear: TireParams = TireParams(cornering_stiffness=5.75e4)
    long_usage_max: float = Field(
        0.95, gt=0.3, le=1.0, description="ABS: max |F_x| / (mu F_z) per front wheel [-]")
    rear_usage_max: float = Field(
        0.8, gt=0.3, le=1.0, description="EBD/TCS: max |F_x| / (mu F_z) per rear wheel [-]; "
        "below the front's, so that the rear keeps lateral grip (yaw stability) under "
        "full braking or full drive")
    drive_force_max: float = Field(1.0e4, gt=0, le=1e6, description="F_d0 at D = 1, v = 0 [N]")
    drive_force_slope: float = Field(60.0, ge=0, le=1e4, description="F_d1 [N s/m]")
    drive_power_max: float = Field(1.0e5, gt=1e3, le=1e7, description="P_max [W]")
    brake_gain: float = Field(8.8e3, gt=0, le=1e6, description="dF_b/d|D| at D = 0 [N]")
    brake_force_max: float = Field(1.5e4, gt=0, le=1e6, description="F_b at D = −1 [N]")
    brake_front_share: float = Field(0.65, ge=0.3, le=0.9, description="brake balance [-]")
    f_roll: float = Field(0.012, ge=0, le=0.1, description="rolling-resistance coefficient [-]")
    rho_air: float = Field(1.225, ge=0, le=2, description="air density [kg/m^3]")
    c_drag: float = Field(0.30, ge=0, le=2, description="drag coefficient c_D [-]")
    frontal_area: float = Field(2.2, ge=0, le=20, description="A_f [m^2]")
    c_side_slope: float = Field(
        3.0, ge=0, le=10, description="dC_S/dβ, side force per dynamic pressure and A_f [1/rad]")
    cp_offset: float = Field(
        0.93, ge=-5, le=5, description="aerodynamic centre of pressure ahead of the CoG [m]")
    tau_steer: float = Field(0.1, ge=0.01, le=1.0, description="steering lag [s]")
    steer_rate_max: float = Field(1.0, gt=0, le=20, description="steering rate limit [rad/s]")
    steer_max: float = Field(0.55, gt=0, le=1.2, description="steering stop [rad]")
    tau_drive: float = Field(0.15, ge=0.01, le=2.0, description="drive/brake lag [s]")
    v_min_guard: float = Field(
        1.0, gt=0, le=5, description="wheel speed below which slip angles use it [m/s]")

    @model_validator(mode="after")
    def _check(self) -> "PlantParams":
        if self.brake_gain > self.brake_force_max:
            raise ValueError(
                f"brake_gain ({self.brake_gain}) must not exceed brake_force_max "
                f"({self.brake_force_max}): the pedal map would not be monotone")
        return self

    @property
    def wheelbase_m(self) -> float:
        """l_f + l_r [m]."""
        return self.lf + self.lr

    @property
    def static_loads(self) -> tuple[float, float]:
        """Static load per tire (front, rear) [N]; the tires' reference loads F_z0."""
        w = self.m * G / (2.0 * self.wheelbase_m)
        return w * self.lr, w * self.lf

    @property
    def drag_coefficient(self) -> float:
        """½ ρ c_D A_f [kg/m], the aerodynamic drag force per v²."""
        return 0.5 * self.rho_air * self.c_drag * self.frontal_area

    @classmethod
    def matching(cls, vehicle: VehicleParams, v_cal: float = 20.0, **overrides) -> "PlantParams":
        """A plant calibrated to agree with ``vehicle``'s nominal model at small slip.

        Copies mass, inertia and geometry, gives each tire half its axle's nominal
        cornering stiffness, the drive map the nominal (C_m1, C_m2), the brake map the
        nominal slope C_m1 − C_m2 v_cal at ``v_cal`` [m/s], and chooses f_r and c_D so
        rolling resistance and drag equal C_roll and C_d. ``overrides`` (field=value,
        nested dicts for ``front``/``rear``) are applied last; the result is validated.
        """
        base = cls()
        data = base.model_dump()
        data.update(
            m=vehicle.m, Iz=vehicle.Iz, lf=vehicle.lf, lr=vehicle.lr,
            front={**data["front"], "cornering_stiffness": vehicle.Cf / 2},
            rear={**data["rear"], "cornering_stiffness": vehicle.Cr / 2},
            drive_force_max=vehicle.Cm1, drive_force_slope=vehicle.Cm2,
            brake_gain=max(vehicle.Cm1 - vehicle.Cm2 * v_cal, 1.0),
            f_roll=vehicle.Croll / (vehicle.m * G),
            c_drag=vehicle.Cd / (0.5 * base.rho_air * base.frontal_area),
        )
        return build(cls, data).replace(**overrides)

    def spread(self, rng_or_seed: int | np.random.Generator | None, mass: float = 0.2,
               cornering: float = 0.15, **others) -> "PlantParams":
        """A randomly perturbed copy of this car: one car of a platoon of similar cars.

        Parameters
        ----------
        rng_or_seed : int, numpy.random.Generator or None
            Source of the draws; the same seed gives the same car.
        mass, cornering : float
            Relative half-ranges of the mass (yaw inertia follows) and of the tyres'
            cornering stiffness, e.g. 0.2 = ±20 %.
        **others
            The remaining :class:`ParameterSpread` fields (``friction``, ``drag``,
            ``brake``, ``distribution``).

        See :meth:`ParameterSpread.apply` for what is scaled and how.
        """
        return ParameterSpread(mass=mass, cornering=cornering, **others).apply(self, rng_or_seed)


class PlantNoise(Frozen):
    """Seeded Gaussian noise of a plant (zero by default: a deterministic plant).

    ``process_std`` are standard deviations of accelerations added to
    (v̇_x, v̇_y, ω̇) [m/s², m/s², rad/s²], redrawn at every ``step`` and held over it;
    ``measurement_std`` of the noise added to ``[X, Y, phi, vx, vy, omega]`` by
    ``measure()`` [m, m, rad, m/s, m/s, rad/s].
    """

    process_std: tuple[NonNeg, NonNeg, NonNeg] = (0.0, 0.0, 0.0)
    measurement_std: tuple[NonNeg, NonNeg, NonNeg, NonNeg, NonNeg, NonNeg] = (0.0,) * 6


Spread = Annotated[float, Field(ge=0.0, le=0.5)]


class ParameterSpread(Frozen):
    """How much the cars of a platoon differ: relative half-ranges of scale factors.

    Each factor is ``1 + r`` with ``r`` drawn in [−half-range, +half-range]: uniformly
    (``distribution="uniform"``), or from a normal of σ = half-range / 2 truncated at
    ±2σ (``"truncnorm"``: most cars near nominal, none beyond the bound). Defaults: mass
    ±20 %, cornering stiffness ±15 % (realism issue 10, item 2), the rest 0.
    """

    mass: Spread = Field(0.2, description="mass (and yaw inertia) half-range [-]")
    cornering: Spread = Field(0.15, description="tyre cornering stiffness half-range [-]")
    friction: Spread = Field(0.0, description="tyre peak friction half-range [-]")
    drag: Spread = Field(0.0, description="drag coefficient c_D half-range [-]")
    brake: Spread = Field(0.0, description="brake force map half-range [-]")
    distribution: Literal["uniform", "truncnorm"] = "uniform"

    def factors(self, rng_or_seed: int | np.random.Generator | None) -> dict[str, float]:
        """The scale factors ``{field: 1 + r}`` of one car (always five draws, in field
        order, so a seed gives the same mass whatever the other half-ranges are)."""
        rng = np.random.default_rng(rng_or_seed)
        names = ("mass", "cornering", "friction", "drag", "brake")
        if self.distribution == "uniform":
            unit = rng.uniform(-1.0, 1.0, len(names))
        else:  # σ = 1/2 of the bound, truncated at ±2σ by redrawing (≈ 4.6 % redrawn)
            unit = rng.normal(0.0, 0.5, len(names))
            while np.any(bad := np.abs(unit) > 1.0):
                unit[bad] = rng.normal(0.0, 0.5, int(bad.sum()))
        return {n: 1.0 + getattr(self, n) * float(x) for n, x in zip(names, unit)}

    def apply(self, params: "PlantParams", rng_or_seed) -> "PlantParams":
        """``params`` with this spread's factors drawn from ``rng_or_seed`` applied.

        The yaw inertia scales with the mass (the radius of gyration √(I_z/m) and the CoG
        position are kept: extra mass distributed like the car's own; a payload at the CoG
        would raise I_z less). Cornering stiffness and peak friction scale both axles
        together (one set of tyres per car), the brake factor scales the whole pedal map
        (gain and maximum), the drag factor c_D. The tyres' reference load stays the
        static load, so the load-dependent shapes move with the mass.
        """
        f = self.factors(rng_or_seed)

        def axle(t: TireParams) -> dict:
            return {"cornering_stiffness": t.cornering_stiffness * f["cornering"],
                    "mu": t.mu * f["friction"]}

        return params.replace(
            m=params.m * f["mass"], Iz=params.Iz * f["mass"],
            front=axle(params.front), rear=axle(params.rear),
            c_drag=params.c_drag * f["drag"],
            brake_gain=params.brake_gain * f["brake"],
            brake_force_max=params.brake_force_max * f["brake"])
