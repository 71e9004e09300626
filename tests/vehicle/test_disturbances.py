"""Plant disturbances (vehicle/disturbance.py): wind, gusts, turbulence, μ patches, spread.

Each physics claim is checked against a computation written here from the formulas:
steady crosswind (force and moment balance with linear tyres), the steady speed of the
drag law with a head or tail wind, the 1 − cos gust law, friction-limited braking, the
wheel positions over a patch edge, and sample statistics of the parameter spread.
"""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from platoonmpc import config
from platoonmpc.errors import ConfigError
from platoonmpc.road.files import load_road
from platoonmpc.vehicle import DualTrackPlant, PlantNoise, PlantParams
from platoonmpc.vehicle.disturbance import (
    Disturbance, DisturbanceConfig, FrictionPatch, RoadGust, RoadPatch, gust_on_road,
    patch_on_road,
)
from platoonmpc.vehicle.plant_model import CALM, NE, NW, NZ, plant_rhs
from platoonmpc.vehicle.plant_params import ParameterSpread

G = 9.81
PP = PlantParams()
Q_SIDE = 0.5 * PP.rho_air * PP.frontal_area * PP.c_side_slope  # ½ρ A C_S' [kg/m /rad]


def straight_patch(x0, x1, mu, y0=-20.0, y1=20.0):
    return {"polygon": [[x0, y0], [x1, y0], [x1, y1], [x0, y1]], "mu": mu}


def hold_course(plant, v0, seconds, dt=0.05, D0=0.2):
    """Drive with a PI heading hold (φ → 0) and a P speed hold; returns the last z."""
    plant.reset([0.0, 0.0, 0.0, v0, 0.0, 0.0], [D0, 0.0])
    integral = 0.0
    for _ in range(int(round(seconds / dt))):
        z = plant.internal_state
        integral += z[2] * dt
        delta = -2.0 * z[2] - 1.0 * integral - 0.3 * z[5]
        plant.step([D0 + 0.5 * (v0 - z[3]), delta], dt)
    return plant.internal_state


# ---------------------------------------------------------------------- wind
def test_steady_crosswind_balances_tyre_forces_and_crabs_as_linear_tyres_predict():
    W = 10.0  # m/s blowing towards +Y: from the right of a car heading along +X
    car = DualTrackPlant(disturbance={"wind": {"speed_mps": W, "direction_deg": 90.0}})
    z = hold_course(car, 25.0, 40.0)
    phi, vx, vy, om = z[2], z[3], z[4], z[5]
    assert abs(phi) < 1e-5 and abs(om) < 1e-6  # steady and straight
    # side force by hand: body wind w_y = W cos φ, u_r = v_x − W sin φ
    w_y, u_r = W * math.cos(phi), vx - W * math.sin(phi)
    F_side = Q_SIDE * math.hypot(u_r, w_y) * w_y
    assert F_side > 900.0  # ≈ 1.1 kN: a strong crosswind
    # lateral balance: the tyres' ground force (lagged state a_y,g = ΣF_y/m) = −F_side
    assert z[9] * PP.m == pytest.approx(-F_side, rel=1e-6)
    # moment balance about the CoG, side force at x_cp, linear tyres (2 per axle):
    # F_yf = −F (l_r + x_cp)/L, F_yr = −F (l_f − x_cp)/L,
    # α_r = −v_y/v_x, α_f = δ − v_y/v_x
    L, xcp = PP.wheelbase_m, PP.cp_offset
    Kf, Kr = 2 * PP.front.cornering_stiffness, 2 * PP.rear.cornering_stiffness
    beta = F_side * (PP.lf - xcp) / (L * Kr)
    delta = beta - F_side * (PP.lr + xcp) / (L * Kf)
    drift = vx * math.sin(phi) + vy * math.cos(phi)  # world Ẏ: the car crabs downwind
    assert drift > 0.0
    assert drift == pytest.approx(beta * vx, rel=0.04)
    assert z[6] == pytest.approx(delta, rel=0.04)  # steers into the wind (δ < 0)
    assert delta < 0.0


def steady_speed(D, headwind):
    """Speed where D (F_d0 − F_d1 v) = ½ρ c_D A (v + headwind)² + f_r m g."""
    def excess(v):
        return (D * (PP.drive_force_max - PP.drive_force_slope * v)
                - PP.drag_coefficient * (v + headwind) * abs(v + headwind) - PP.f_roll * PP.m * G)
    return brentq(excess, 0.5, 80.0)


@pytest.mark.parametrize("headwind", [0.0, 10.0, -10.0])
def test_head_and_tail_wind_move_the_steady_speed_as_the_drag_law_predicts(headwind):
    D = 0.08
    wind = {"speed_mps": abs(headwind), "direction_deg": 180.0 if headwind > 0 else 0.0}
    car = DualTrackPlant(disturbance={"wind": wind})
    v_ref = steady_speed(D, headwind)
    car.reset([0.0, 0.0, 0.0, v_ref + 3.0, 0.0, 0.0], [D, 0.0])
    for _ in range(4000):  # 400 s: the speed settles with τ = m/(2 c_D' v) ≈ 65 s
        v = car.step([D, 0.0], 0.1)[3]
    assert v == pytest.approx(v_ref, abs=2e-3)
    assert steady_speed(D, 10.0) < steady_speed(D, 0.0) - 5.0  # the cases differ


def rhs_function():
    z, u, w, e = (ca.SX.sym(n, k) for n, k in (("z", NZ), ("u", 2), ("w", NW), ("e", NE)))
    return ca.Function("f", [z, u, w, e], [plant_rhs(PP, z, u, w, e)])


def test_one_minus_cos_gust_wind_and_force_follow_the_formula_over_time():
    x0, H, U = 60.0, 20.0, 12.0  # entry line x = 60 m, gradient 20 m, peak 12 m/s
    cfg = {"wind": {"gusts": [{"at_xy": [x0, 0.0], "axis_deg": 0.0, "gradient_m": H,
                               "amplitude_mps": U, "direction_deg": 90.0}]}}
    car, f = DualTrackPlant(disturbance=cfg), rhs_function()
    car.reset([40.0, 0.0, 0.0, 25.0, 0.0, 0.0])
    peak, forces = 0.0, []
    for _ in range(150):  # 3 s at 25 m/s: through the 40 m gust and out
        z = car.internal_state
        car.step([0.1, 0.0], 0.02)
        e = car.disturbance_input
        s = z[0] - x0  # distance penetrated at the start of the step
        U_s = 0.5 * U * (1 - math.cos(math.pi * s / H)) if 0.0 <= s <= 2 * H else 0.0
        assert e[0] == pytest.approx(0.0, abs=1e-12) and e[1] == pytest.approx(U_s, abs=1e-9)
        # the force the plant's equations apply: ṽ_y, ω̇ with wind minus calm, same state
        dx = np.asarray(f(z, [0.1, 0.0], np.zeros(NW), e) - f(z, [0.1, 0.0], np.zeros(NW), CALM))
        w_y, u_r = U_s * math.cos(z[2]), z[3] - U_s * math.sin(z[2])
        F = Q_SIDE * math.hypot(u_r, w_y) * w_y
        assert dx[4, 0] * PP.m == pytest.approx(F, rel=1e-9, abs=1e-9)
        assert dx[5, 0] * PP.Iz == pytest.approx(PP.cp_offset * F, rel=1e-9, abs=1e-9)
        peak = max(peak, U_s)
        forces.append(F)
    assert peak > 0.99 * U and forces[-1] == 0.0  # it passed through the whole gust
    assert max(forces) == pytest.approx(Q_SIDE * math.hypot(25.0, U) * U, rel=0.02)


def test_turbulence_is_seeded_with_the_dryden_variance_and_correlation():
    cfg = config.build(DisturbanceConfig, {"wind": {"turbulence_std_mps": 1.5,
                                                    "turbulence_length_m": 30.0}})
    z = np.array([0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])

    def series(seed, n=20000, dt=0.1):
        d = Disturbance(cfg, PP, np.random.default_rng(seed))
        return np.array([d.sample(z, dt)[:2].copy() for _ in range(n)])

    a, b, c = series(4), series(4), series(5)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.1
    assert a.std(axis=0) == pytest.approx([1.5, 1.5], rel=0.08)
    rho = np.corrcoef(a[:-1, 0], a[1:, 0])[0, 1]
    assert rho == pytest.approx(math.exp(-0.1 * 20.0 / 30.0), abs=0.01)  # e^(−dt V/L)


def test_turbulence_does_not_change_the_process_noise_stream():
    noise = PlantNoise(process_std=(0.3, 0.3, 0.05))
    calm = DualTrackPlant(noise=noise, seed=9)
    gusty = DualTrackPlant(noise=noise, seed=9, disturbance={"wind": {"turbulence_std_mps": 1.0}})
    for car in (calm, gusty):
        car.reset([0, 0, 0, 20.0, 0, 0])
    ws = [(calm.step([0.1, 0], 0.1), calm._w.copy(), gusty.step([0.1, 0], 0.1), gusty._w.copy())
          for _ in range(5)]
    for _, w_calm, _, w_gusty in ws:
        np.testing.assert_array_equal(w_calm, w_gusty)
    assert np.abs(ws[-1][0] - ws[-1][2]).max() > 1e-4  # the turbulence itself acts


# ---------------------------------------------------------------------- μ patches
def full_brake(car, v0=25.0, brake_at_x=-1e9, seconds=2.0, dt=0.1):
    car.reset([0.0, 0.0, 0.0, v0, 0.0, 0.0])
    xs = []
    for _ in range(int(round(seconds / dt))):
        D = -1.0 if car.state[0] >= brake_at_x else 0.0
        xs.append(car.step([D, 0.0], dt))
    return np.array(xs)


def test_braking_on_a_low_mu_patch_is_capped_near_its_friction():
    mu = 0.3
    on_patch = DualTrackPlant(disturbance={"patches": [straight_patch(-50.0, 500.0, mu)]})
    x = full_brake(on_patch)
    decel = -(x[14, 3] - x[4, 3]) / 1.0  # after the 0.15 s brake lag
    drag = PP.drag_coefficient * x[4, 3] ** 2 / PP.m
    assert 0.9 * mu * G <= decel <= mu * G + drag
    # the patch is the plant with its tyres' μ scaled by 0.3 (a recompiled plant; at the
    # same RK4 step: the slick tyres' lighter load transfer alone would allow a longer one)
    slick = PP.replace(front={"mu": mu * PP.front.mu}, rear={"mu": mu * PP.rear.mu})
    np.testing.assert_allclose(x, full_brake(DualTrackPlant(slick, max_step=on_patch.sub_step)),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(on_patch.disturbance_input[2:], [mu] * 4)


def test_outside_the_patch_the_car_brakes_as_before_and_slides_in_it():
    x0 = 35.0  # braking from 10 m at 25 m/s, the car meets the patch at ≈ 15 m/s
    cfg = {"patches": [straight_patch(x0, 300.0, 0.3)]}
    dry, mixed = DualTrackPlant(), DualTrackPlant(disturbance=cfg)
    xd = full_brake(dry, brake_at_x=10.0, seconds=8.0)
    xm = full_brake(mixed, brake_at_x=10.0, seconds=8.0)
    before = xm[:, 0] + PP.lf < x0 - 2.6  # no wheel within a step's travel of the patch
    assert before.sum() >= 10
    np.testing.assert_array_equal(xm[before], xd[before])  # bit for bit
    a_dry, a_mix = -np.diff(xd[:, 3]) / 0.1, -np.diff(xm[:, 3]) / 0.1
    assert a_dry[7:14].min() > 0.9 * G  # ≈ 0.95 g once the brake pressure is up
    inside = (xm[:-1, 0] - PP.lr > x0 + 2.6) & (xm[1:, 3] > 0.5)
    assert inside.sum() >= 20
    assert np.all(a_mix[inside] < 0.3 * G + 0.05) and np.all(a_mix[inside] > 0.85 * 0.3 * G)
    assert xm[-1, 0] > xd[-1, 0] + 10.0  # it stops much later


def test_front_axle_enters_the_patch_first_and_each_wheel_at_its_position():
    x0, v, dt = 100.0, 20.0, 0.01
    car = DualTrackPlant(disturbance={"patches": [straight_patch(x0, 400.0, 0.3)]})
    car.reset([95.0, 0.0, 0.0, v, 0.0, 0.0], [0.05, 0.0])
    t_front = t_rear = None
    for k in range(100):
        X = car.state[0]
        car.step([0.05, 0.0], dt)
        mu = car.disturbance_input[2:]
        # independent: a wheel is on the patch iff its axle is past the entry line
        expect = np.where(np.array([X + PP.lf] * 2 + [X - PP.lr] * 2) >= x0, 0.3, 1.0)
        np.testing.assert_array_equal(mu, expect)
        if t_front is None and mu[0] < 1.0:
            t_front = k * dt
        if t_rear is None and mu[2] < 1.0:
            t_rear = k * dt
    assert t_front < t_rear
    assert t_rear - t_front == pytest.approx(PP.wheelbase_m / v, abs=dt)


def test_a_patch_under_one_side_gives_split_mu_per_wheel():
    # left wheels (y > 0) on ice, right wheels dry: the axle has both
    car = DualTrackPlant(disturbance={"patches": [straight_patch(0.0, 200.0, 0.1, 0.0, 10.0)]})
    car.reset([20.0, 0.0, 0.0, 20.0, 0.0, 0.0])
    car.step([0.0, 0.0], 0.1)
    np.testing.assert_array_equal(car.disturbance_input[2:], [0.1, 1.0, 0.1, 1.0])
    car.reset([20.0, 0.0, 0.0, 20.0, 0.0, 0.0])
    for _ in range(5):
        x = car.step([-1.0, 0.0], 0.1)
    assert x[5] < -0.05  # braking pulls the car towards the grippy right side


def test_later_patches_lie_on_top_of_earlier_ones():
    cfg = config.build(DisturbanceConfig, {"patches": [straight_patch(0.0, 100.0, 0.5),
                                                       straight_patch(40.0, 60.0, 1.2)]})
    d = Disturbance(cfg, PP)
    assert d.road_mu([20.0, 0.0, 0.0]) == [0.5] * 4
    assert d.road_mu([50.0, 0.0, 0.0]) == [1.2] * 4
    assert d.road_mu([200.0, 0.0, 0.0]) == [1.0] * 4


def winding_number(poly, x, y):
    """Independent point-in-polygon: the turns of the polygon around (x, y)."""
    d = np.asarray(poly) - [x, y]
    ang = np.arctan2(d[:, 1], d[:, 0])
    step = np.diff(np.r_[ang, ang[0]])
    return round(float(np.sum((step + np.pi) % (2 * np.pi) - np.pi)) / (2 * np.pi))


@pytest.mark.parametrize("shape", ["star", "L"])
def test_point_in_polygon_agrees_with_the_winding_number(shape):
    if shape == "star":  # concave, 14 vertices, no two of the same height
        k = np.arange(14)
        r = np.where(k % 2 == 0, 30.0, 12.0)
        poly = np.c_[r * np.cos(2 * np.pi * k / 14 + 0.1), r * np.sin(2 * np.pi * k / 14 + 0.1)]
    else:  # concave with horizontal and vertical edges
        poly = np.array([[0, 0], [40, 0], [40, 10], [10, 10], [10, 30], [0, 30]], float)
    d = Disturbance(DisturbanceConfig(patches=({"polygon": poly.tolist(), "mu": 0.5},)), PP)
    rng = np.random.default_rng(0)
    pts = rng.uniform(poly.min(axis=0) - 5, poly.max(axis=0) + 5, size=(3000, 2))
    got = np.array([d.mu_at(x, y) == 0.5 for x, y in pts])
    want = np.array([winding_number(poly, x, y) != 0 for x, y in pts])
    assert 300 < got.sum() < 2700
    np.testing.assert_array_equal(got, want)


def test_patch_on_road_covers_the_chosen_lanes_between_the_arc_lengths():
    road = load_road("circle")  # R = 200 m, two lanes: a curved polygon
    cl = road.centerline
    patch = patch_on_road(road, 100.0, 180.0, 0, 0.3)
    d = Disturbance(DisturbanceConfig(patches=(patch,)), PP)

    def inside(s, offset):
        f = cl.frame(np.array([s]))
        p = f.xy[0] + offset * f.normal[0]
        return d.mu_at(p[0], p[1]) == 0.3

    lane0, lane1 = road.lane_offset(0), road.lane_offset(1)
    assert all(inside(s, lane0) for s in (101.0, 140.0, 179.0))
    assert all(inside(s, lane0 + dy) for s in (120.0, 160.0) for dy in (-1.7, 1.7))
    assert not any(inside(s, lane1) for s in (101.0, 140.0, 179.0))
    assert not inside(99.0, lane0) and not inside(181.0, lane0)
    both = patch_on_road(road, 1250.0, 10.0, [0, 1], 0.3)  # across the start of the lap
    d = Disturbance(DisturbanceConfig(patches=(both,)), PP)
    assert inside(2.0, lane0) and inside(2.0, lane1) and inside(1253.0, lane1)
    assert not inside(20.0, lane0) and not inside(1240.0, lane1)
    band = patch_on_road(cl, 100.0, 180.0, 3.0, 0.3, offset_m=lane1)  # a width, offset
    d = Disturbance(DisturbanceConfig(patches=(band,)), PP)
    assert inside(140.0, lane1) and not inside(140.0, lane0)


def test_road_items_are_placed_by_on_road():
    road = load_road("straight")
    cfg = config.build(DisturbanceConfig, {
        "road_patches": [{"s_from_m": 100.0, "s_to_m": 200.0, "lanes": [1], "mu": 0.4}],
        "road_gusts": [{"s_m": 300.0, "gradient_m": 25.0, "amplitude_mps": 8.0}]})
    with pytest.raises(ValueError, match="on_road"):
        DualTrackPlant(disturbance=cfg)
    placed = cfg.on_road(road)
    assert not placed.road_patches and len(placed.patches) == 1 and len(placed.wind.gusts) == 1
    d = Disturbance(placed, PP)
    y1 = road.lane_offset(1)
    assert d.road_mu([150.0, y1, 0.0]) == [0.4] * 4
    assert d.wind_at(325.0, y1) == pytest.approx((0.0, 8.0), abs=1e-9)  # s = H: the peak
    g = gust_on_road(road, 300.0, 25.0, 8.0, relative_direction_deg=-90.0)
    assert g.direction_deg == pytest.approx(-90.0) and g.axis_deg == pytest.approx(0.0)


# ---------------------------------------------------------------------- default = before
def drive_mixed(car, steps=60):
    car.reset([1.0, -2.0, 0.3, 22.0, 0.1, 0.02], [0.1, 0.01])
    return np.array([car.step([0.5 * math.sin(0.1 * k), 0.04 * math.sin(0.2 * k)], 0.1)
                     for k in range(steps)])


def test_calm_and_unreached_disturbances_leave_the_plant_bit_for_bit_unchanged():
    far = {"patches": [straight_patch(5e4, 5e4 + 100.0, 0.2)],
           "wind": {"gusts": [{"at_xy": [-5e4, 0.0]}]}}
    noise = PlantNoise(process_std=(0.2, 0.2, 0.02), measurement_std=(0.1,) * 6)
    ref = drive_mixed(DualTrackPlant(noise=noise, seed=2))
    for dist in (None, DisturbanceConfig(), far):
        np.testing.assert_array_equal(
            drive_mixed(DualTrackPlant(noise=noise, seed=2, disturbance=dist)), ref)
    assert DisturbanceConfig().calm and not config.build(DisturbanceConfig, far).calm


# ---------------------------------------------------------------------- parameter spread
def test_spread_statistics_over_many_seeds():
    base = PlantParams()
    cars = [base.spread(seed) for seed in range(1500)]
    m = np.array([c.m for c in cars]) / base.m
    k_f = np.array([c.front.cornering_stiffness for c in cars]) / base.front.cornering_stiffness
    k_r = np.array([c.rear.cornering_stiffness for c in cars]) / base.rear.cornering_stiffness
    iz = np.array([c.Iz for c in cars]) / base.Iz
    for f, half in ((m, 0.2), (k_f, 0.15)):
        assert 1 - half <= f.min() and f.max() <= 1 + half  # bounded
        assert f.min() < 1 - 0.97 * half and f.max() > 1 + 0.97 * half  # and filled
        assert f.mean() == pytest.approx(1.0, abs=4 * half / math.sqrt(3 * len(f)))
        assert f.std() == pytest.approx(half / math.sqrt(3), rel=0.06)  # uniform
    np.testing.assert_allclose(iz, m, rtol=1e-12)  # radius of gyration kept
    np.testing.assert_allclose(k_r, k_f, rtol=1e-12)  # one set of tyres per car
    assert abs(np.corrcoef(m, k_f)[0, 1]) < 0.1  # independent draws
    assert all(c.lf == base.lf and c.front.mu == base.front.mu for c in cars[:50])
    assert base.spread(7) == base.spread(7) and base.spread(7) != base.spread(8)


def test_truncated_normal_spread_has_the_truncated_variance():
    spread = ParameterSpread(mass=0.2, cornering=0.0, distribution="truncnorm")
    m = np.array([spread.factors(s)["mass"] for s in range(4000)])
    # σ = 0.1 truncated at ±2σ: variance σ² (1 − 2·2φ(2) / (2Φ(2) − 1))
    phi2, Phi2 = math.exp(-2.0) / math.sqrt(2 * math.pi), 0.5 * (1 + math.erf(2 / math.sqrt(2)))
    std = 0.1 * math.sqrt(1 - 4 * phi2 / (2 * Phi2 - 1))
    assert m.std() == pytest.approx(std, rel=0.05)
    assert np.abs(m - 1).max() <= 0.2
    assert spread.factors(3)["cornering"] == 1.0


# ---------------------------------------------------------------------- configuration
@pytest.mark.parametrize("data,field", [
    ({"wind": {"speed_mps": -1.0}}, r"DisturbanceConfig\.wind\.speed_mps"),
    ({"wind": {"speed": 5.0}}, r"DisturbanceConfig\.wind\.speed"),
    ({"wind": {"gusts": [{"at_xy": [0, 0], "gradient_m": 0.5}]}},
     r"DisturbanceConfig\.wind\.gusts\.0\.gradient_m"),
    ({"wind": {"gusts": [{"gradient_m": 10.0}]}}, r"DisturbanceConfig\.wind\.gusts\.0\.at_xy"),
    ({"wind": {"turbulence_std_mps": float("nan")}},
     r"DisturbanceConfig\.wind\.turbulence_std_mps"),
    ({"patches": [{"polygon": [[0, 0], [1, 0], [1, 1]], "mu": 3.0}]},
     r"DisturbanceConfig\.patches\.0\.mu"),
    ({"patches": [{"polygon": [[0, 0], [1, 0]], "mu": 0.3}]},
     r"DisturbanceConfig\.patches\.0\.polygon"),
    ({"patches": [{"polygon": [[0, 0], [1, 1], [2, 2]], "mu": 0.3}]},
     r"DisturbanceConfig\.patches\.0.*no area"),
    ({"road_patches": [{"s_from_m": 0, "s_to_m": 5, "lanes": [0], "width_m": 3.0, "mu": 0.3}]},
     r"DisturbanceConfig\.road_patches\.0.*exactly one"),
])
def test_bad_disturbance_config_names_the_field(data, field):
    with pytest.raises(ConfigError, match=field):
        config.build(DisturbanceConfig, data)
    with pytest.raises(ConfigError, match=field):  # the plant validates a dict the same way
        DualTrackPlant(disturbance=data)


def test_bad_spread_and_aero_params_name_the_field():
    with pytest.raises(ConfigError, match=r"ParameterSpread\.mass"):
        config.build(ParameterSpread, {"mass": 0.7})
    with pytest.raises(ConfigError, match=r"ParameterSpread\.distribution"):
        config.build(ParameterSpread, {"distribution": "gauss"})
    with pytest.raises(ConfigError, match=r"PlantParams\.c_side_slope"):
        config.build(PlantParams, {"c_side_slope": -1.0})
    with pytest.raises(ValueError, match="^disturbance must be"):
        DualTrackPlant(disturbance=3)


def test_a_json_disturbance_round_trips():
    cfg = config.build(DisturbanceConfig, {
        "wind": {"speed_mps": 8.0, "direction_deg": 90.0, "turbulence_std_mps": 1.0,
                 "gusts": [{"at_xy": [500.0, 0.0], "gradient_m": 30.0, "amplitude_mps": 10.0}]},
        "patches": [straight_patch(800.0, 900.0, 0.3)]})
    again = config.build(DisturbanceConfig, cfg.model_dump(mode="json"))
    assert again == cfg and isinstance(again.patches[0], FrictionPatch)
    assert RoadPatch(s_from_m=0, s_to_m=10, width_m=3.0, mu=0.5).lanes is None
    assert RoadGust(s_m=10.0).relative_direction_deg == 90.0
