"""Vehicle parameters of the paper's passenger car (Section IV) and their sources.

The paper fixes only the body (4.75 x 1.8 x 1.4 m), the mass (1300 kg) and the wheelbase
(2.8 m). The rest are chosen from published passenger-car data:

* yaw inertia: the classic estimate I_z ≈ m l_f l_r (Rajamani, *Vehicle Dynamics and
  Control*, 2nd ed., 2012, Sec. 2.3; Milliken & Milliken, *Race Car Vehicle Dynamics*,
  1995, "dynamic index" ≈ 1): 1300 · 1.3 · 1.5 ≈ 2535 kg m²;
* CoG 1.3 m behind the front axle (≈ 54 % front weight, typical front-engine saloon);
* axle cornering stiffnesses C_f = 1.0e5, C_r = 1.15e5 N/rad: within the 8e4–1.2e5 N/rad
  per axle given for mid-size cars by Rajamani (Table 2.1 example, 2 × 4e4–6e4 per tire);
  C_r l_r > C_f l_f makes the car understeer, as production cars do;
* drive/brake law F_rx = (C_m1 − C_m2 v_x) D − C_roll − C_d v_x²: C_m1 = 1.0e4 N gives
  ≈ 7.7 m/s² at D = ±1 from rest, C_m2 = 60 N s/m leaves ≈ 6.3 m/s² at 30 m/s;
* rolling resistance C_roll = f_r m g with f_r = 0.012 (Gillespie, *Fundamentals of
  Vehicle Dynamics*, 1992, Ch. 4: 0.01–0.015 on asphalt): ≈ 153 N;
* aerodynamic drag C_d = ½ ρ c_D A_f with ρ = 1.225 kg/m³, c_D = 0.30, A_f = 2.2 m²
  (frontal area ≈ 0.85 · 1.8 · 1.4 m): ≈ 0.404 kg/m;
* steering limit 0.5 rad at the road wheel (≈ 30°, Ackermann-range of a saloon), steering
  rate ≤ 0.6 rad/s at the road wheel (≈ 9 rad/s = 500 °/s at the hand wheel with a 15:1
  ratio — an assertive but human steering speed), D rate ≤ 3 /s (full brake in ≈ 0.35 s).

Each car of a platoon carries its own :class:`VehicleParams`, so platoons may be
heterogeneous.
"""

from __future__ import annotations

from pydantic import Field, model_validator

from ..config import Frozen

G = 9.81  # m/s²


class VehicleParams(Frozen):
    """Parameters of the nominal single-track model (paper eq. 1) and of the body.

    Units: SI throughout (m, kg, s, N, rad).
    """

    length_m: float = Field(4.75, gt=0, le=20)
    width_m: float = Field(1.8, gt=0, le=3)
    height_m: float = Field(1.4, gt=0, le=5)
    m: float = Field(1300.0, gt=100, le=40000, description="mass [kg]")
    lf: float = Field(1.3, gt=0, le=10, description="CoG to front axle [m]")
    lr: float = Field(1.5, gt=0, le=10, description="CoG to rear axle [m]")
    Iz: float = Field(2535.0, gt=10, le=1e6, description="yaw inertia [kg m^2]")
    Cf: float = Field(1.0e5, gt=1e3, le=1e6, description="front axle cornering stiffness [N/rad]")
    Cr: float = Field(1.15e5, gt=1e3, le=1e6, description="rear axle cornering stiffness [N/rad]")
    Cm1: float = Field(1.0e4, gt=0, le=1e6, description="motor gain [N]")
    Cm2: float = Field(60.0, ge=0, le=1e4, description="motor speed decline [N s/m]")
    Croll: float = Field(153.0, ge=0, le=1e4, description="rolling resistance [N]")
    Cd: float = Field(0.404, ge=0, le=10, description="aero drag coefficient [kg/m]")
    D_min: float = Field(-1.0, ge=-1, le=0)
    D_max: float = Field(1.0, ge=0, le=1)
    delta_max: float = Field(0.5, gt=0, le=1.0, description="steering limit [rad]")
    D_rate_max: float = Field(3.0, gt=0, le=100, description="|dD/dt| [1/s]")
    delta_rate_max: float = Field(0.6, gt=0, le=10, description="|d delta/dt| [rad/s]")
    v_min_guard: float = Field(
        1.0, gt=0, le=5,
        description="v_x below which slip angles use this value (division guard) [m/s]",
    )

    @model_validator(mode="after")
    def _check(self) -> "VehicleParams":
        if self.D_min >= self.D_max:
            raise ValueError(f"D_min ({self.D_min}) must be below D_max ({self.D_max})")
        return self

    @property
    def wheelbase_m(self) -> float:
        """l_f + l_r [m]."""
        return self.lf + self.lr

    @property
    def understeer_gradient(self) -> float:
        """K_us = m/L (l_r/C_f − l_f/C_r) [rad s²/m] of the linear bicycle model."""
        return self.m / self.wheelbase_m * (self.lr / self.Cf - self.lf / self.Cr)


PAPER_CAR = VehicleParams()
"""The paper's homogeneous passenger car (Section IV)."""
