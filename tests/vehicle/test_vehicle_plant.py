"""The plant: calibration against eq. (1), saturation, resistances, brakes, noise, API."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from platoonmpc import config
from platoonmpc.errors import ConfigError
from platoonmpc.vehicle import (
    PAPER_CAR, DualTrackPlant, NominalModel, NominalPlant, Plant, PlantNoise, PlantParams,
)

G = 9.81
P = PAPER_CAR


def cruise_D(v):
    """D holding ``v`` on a straight in the nominal model (F_rx = 0)."""
    return (P.Croll + P.Cd * v**2) / (P.Cm1 - P.Cm2 * v)


def drive(plant, v0, delta, seconds, dt=0.1, D=None, gain=0.3):
    """Constant steering; D fixed, or a P-controller holding v0. Returns states (n, 6)."""
    x = np.array([0.0, 0.0, 0.0, v0, 0.0, 0.0])
    d_fix = D
    d0 = cruise_D(v0) if D is None else D
    plant.reset(x, [d0, 0.0]) if isinstance(plant, DualTrackPlant) else plant.reset(x)
    out = []
    for _ in range(int(round(seconds / dt))):
        d = d_fix if d_fix is not None else d0 + gain * (v0 - x[3])
        x = plant.step([d, delta], dt)
        out.append(x)
    return np.array(out)


@pytest.fixture(scope="module")
def plant():
    return DualTrackPlant()


@pytest.fixture(scope="module")
def nominal():
    return NominalPlant(P, max_step=2.5e-3)


@pytest.mark.parametrize("delta", [0.005, 0.01, 0.02])
def test_plant_agrees_with_nominal_in_gentle_steady_cornering(plant, nominal, delta):
    xp = drive(plant, 20.0, delta, 15.0)[-1]
    xn = drive(nominal, 20.0, delta, 15.0)[-1]
    assert xp[3] == pytest.approx(xn[3], rel=0.005)
    assert xp[5] == pytest.approx(xn[5], rel=0.03)  # yaw rate
    assert xp[3] * xp[5] == pytest.approx(xn[3] * xn[5], rel=0.03)  # lateral acceleration
    assert xp[4] == pytest.approx(xn[4], rel=0.05, abs=2e-3)  # lateral velocity


def test_plant_agrees_with_nominal_in_gentle_acceleration(plant, nominal):
    accel = []
    for car in (plant, nominal):
        vx = drive(car, 20.0, 0.0, 4.0, D=0.2)[:, 3]
        accel.append((vx[39] - vx[19]) / 2.0)  # after the actuator lag has settled
    assert accel[0] > 0.8
    assert accel[0] == pytest.approx(accel[1], rel=0.02)


def inertial_acceleration(states, dt):
    """|d²(X, Y)/dt²| by central second differences of the positions [m/s²]."""
    xy = states[:, :2]
    return np.linalg.norm(xy[2:] - 2 * xy[1:-1] + xy[:-2], axis=1) / dt**2


def test_plant_saturates_at_friction_while_nominal_does_not(plant, nominal):
    dt = 0.02
    a_p = inertial_acceleration(drive(plant, 20.0, 0.15, 6.0, dt=dt, D=0.05), dt)
    a_n = inertial_acceleration(drive(nominal, 20.0, 0.15, 6.0, dt=dt, D=0.05), dt)
    drag = PlantParams().drag_coefficient * 20.0**2 / P.m
    # total tire force ≤ Σ μ(F_z) F_z ≤ μ m g (degressive μ), drag on top
    assert a_p.max() <= G + drag + 0.05
    assert a_p.max() > 0.8 * G  # it does reach the limit
    assert a_n.max() > 1.5 * G  # the linear tire model does not know the limit


def test_load_transfer_costs_peak_lateral_grip():
    # degressive μ(F_z): Σ μ(F_z) F_z drops as the outer wheels take more load
    dt, peaks = 0.02, []
    for h in (0.0, 0.55, 0.9):
        car = DualTrackPlant(PlantParams(h_cg=h))
        peaks.append(inertial_acceleration(drive(car, 20.0, 0.15, 4.0, dt=dt, D=0.05), dt).max())
    assert peaks[0] > peaks[1] > peaks[2]
    assert peaks[0] - peaks[2] > 0.2


def test_actuators_follow_first_order_lags():
    pp = PlantParams()
    car = DualTrackPlant(pp)
    car.reset([0, 0, 0, 20.0, 0, 0])
    car.step([0.2, 0.02], 0.1)  # rates 0.2 rad/s, 1.3 /s: below the steering rate limit
    z = car.internal_state
    assert z[6] == pytest.approx(0.02 * (1 - np.exp(-0.1 / pp.tau_steer)), rel=1e-6)
    assert z[7] == pytest.approx(0.2 * (1 - np.exp(-0.1 / pp.tau_drive)), rel=1e-6)


def test_coast_down_matches_independent_longitudinal_ode():
    pp = PlantParams()
    plant = DualTrackPlant(pp)
    vx = drive(plant, 30.0, 0.0, 20.0, D=0.0)[:, 3]
    t = np.arange(1, vx.size + 1) * 0.1
    c_aero, f_roll = pp.drag_coefficient, pp.f_roll * pp.m * G

    def rhs(_t, v):
        return [-(c_aero * v[0] ** 2 + f_roll) / pp.m]

    ref = solve_ivp(rhs, (0.0, t[-1]), [30.0], t_eval=t, rtol=1e-11, atol=1e-11).y[0]
    assert vx[-1] < 27.0  # it does decelerate
    np.testing.assert_allclose(vx, ref, rtol=1e-7)


@pytest.mark.parametrize("mu", [1.0, 0.5])
def test_full_brake_is_friction_limited(mu):
    pp = PlantParams().replace(front={"mu": mu}, rear={"mu": mu})
    vx = drive(DualTrackPlant(pp), 25.0, 0.0, 1.5, D=-1.0)[:, 3]
    decel = -(vx[14] - vx[5]) / 0.9  # after the 0.15 s lag, before standstill
    drag = pp.drag_coefficient * vx[5] ** 2 / pp.m
    assert decel <= mu * G + drag
    assert decel >= 0.85 * mu * G


def test_brakes_do_not_drive_backwards():
    x = drive(DualTrackPlant(), 5.0, 0.0, 4.0, D=-1.0)
    assert x[-1, 3] == pytest.approx(0.0, abs=0.05)
    assert np.all(np.diff(x[:, 0]) >= -1e-9)


def test_power_limit_caps_full_throttle():
    pp = PlantParams()
    vx = drive(DualTrackPlant(pp), 30.0, 0.0, 3.0, D=1.0)[:, 3]
    accel = (vx[-1] - vx[10]) / 1.9
    nominal_accel = (P.Cm1 - P.Cm2 * 31.0 - P.Croll - P.Cd * 31.0**2) / P.m
    assert accel < pp.drive_power_max / (30.0 * pp.m)
    assert accel < 0.6 * nominal_accel


NOISE = PlantNoise(process_std=(0.3, 0.3, 0.05), measurement_std=(0.5, 0.5, 0.01, 0.1, 0.1, 0.01))


def noisy_run(seed):
    plant = DualTrackPlant(noise=NOISE, seed=seed)
    xs, ys = [], []
    plant.reset([0, 0, 0, 20.0, 0, 0])
    for _ in range(20):
        xs.append(plant.step([0.05, 0.01], 0.1))
        ys.append(plant.measure())
    return np.array(xs), np.array(ys)


def test_noise_is_seeded():
    xa, ya = noisy_run(7)
    xb, yb = noisy_run(7)
    xc, yc = noisy_run(8)
    np.testing.assert_array_equal(xa, xb)
    np.testing.assert_array_equal(ya, yb)
    assert np.abs(xa - xc).max() > 1e-3
    assert np.abs(ya - yc).max() > 1e-2
    assert np.abs(ya - xa).max() > 1e-2


def test_measuring_does_not_change_the_true_trajectory():
    xa, _ = noisy_run(3)
    plant = DualTrackPlant(noise=NOISE, seed=3)
    plant.reset([0, 0, 0, 20.0, 0, 0])
    xb = np.array([plant.step([0.05, 0.01], 0.1) for _ in range(20)])
    np.testing.assert_array_equal(xa, xb)


def test_noise_free_plant_measures_the_truth(plant):
    plant.reset([1, 2, 0.1, 20, 0, 0])
    plant.step([0.1, 0.0], 0.1)
    np.testing.assert_array_equal(plant.measure(), plant.state)


def test_step_splits_dt_into_equal_substeps():
    u = [0.1, 0.02]
    coarse, fine = DualTrackPlant(), DualTrackPlant(max_step=5e-4)
    for car in (coarse, fine):
        car.reset([0, 0, 0, 20.0, 0, 0])
    for dt in (0.1, 0.037, 0.1):
        xc, xf = coarse.step(u, dt), fine.step(u, dt)
    np.testing.assert_allclose(xc, xf, rtol=1e-7, atol=1e-8)


def test_nominal_plant_is_the_controller_model():
    model, plant = NominalModel(P), NominalPlant(P)
    x = np.array([0.0, 0.0, 0.1, 18.0, 0.2, 0.05])
    plant.reset(x)
    for u in ([0.2, 0.03], [-0.3, -0.02], [0.0, 0.0]):
        x = model.step(x, u)
        np.testing.assert_allclose(plant.step(u, 0.1), x, rtol=1e-13, atol=1e-13)


class BicycleWrapper:
    """A third-party model wrapped as a plant (the docs/plant.md example, trimmed)."""

    def __init__(self):
        self._x = np.zeros(6)

    @property
    def state(self):
        return self._x.copy()

    def reset(self, state):
        self._x = np.asarray(state, float).copy()

    def step(self, u, dt):
        self._x[0] += self._x[3] * dt
        return self.state


def test_plants_satisfy_the_protocol():
    assert isinstance(DualTrackPlant(), Plant)
    assert isinstance(NominalPlant(), Plant)
    assert isinstance(BicycleWrapper(), Plant)
    assert not isinstance(object(), Plant)


@pytest.mark.parametrize("call,name", [
    (lambda p: p.step([np.nan, 0.0], 0.1), "u"),
    (lambda p: p.step([0.0, 0.0, 0.0], 0.1), "u"),
    (lambda p: p.step([0.0, 0.0], 0.0), "dt"),
    (lambda p: p.step([0.0, 0.0], float("nan")), "dt"),
    (lambda p: p.step([0.0, 0.0], 2.0), "dt"),
    (lambda p: p.reset([0.0] * 5), "state"),
    (lambda p: p.reset([0.0, 0, 0, np.inf, 0, 0]), "state"),
])
@pytest.mark.parametrize("cls", [DualTrackPlant, NominalPlant])
def test_bad_inputs_raise_value_error_naming_the_argument(cls, call, name):
    with pytest.raises(ValueError, match=rf"^{name} must"):
        call(cls())


@pytest.mark.parametrize("data,field", [
    ({"h_cg": -0.1}, r"PlantParams\.h_cg"),
    ({"tau_steer": 0.0}, r"PlantParams\.tau_steer"),
    ({"front": {"mu": 5.0}}, r"PlantParams\.front\.mu"),
    ({"rear": {"E": 1.0}}, r"PlantParams\.rear\.E"),
    ({"brake_gain": 2e4}, "brake_gain"),
    ({"wheels": 4}, r"PlantParams\.wheels"),
])
def test_bad_plant_params_name_the_field(data, field):
    with pytest.raises(ConfigError, match=field):
        config.build(PlantParams, data)


def test_bad_noise_names_the_field():
    with pytest.raises(ConfigError, match=r"PlantNoise\.process_std\.1"):
        config.build(PlantNoise, {"process_std": [0.1, -0.1, 0.0]})
    with pytest.raises(ConfigError, match=r"PlantNoise\.measurement_std"):
        config.build(PlantNoise, {"measurement_std": [0.1] * 5})


def test_defaults_are_calibrated_to_the_paper_car():
    pp, cal = PlantParams(), PlantParams.matching(P)
    # per-tire cornering stiffness at the static load = half the nominal axle stiffness
    assert 2 * pp.front.cornering_stiffness == P.Cf and 2 * pp.rear.cornering_stiffness == P.Cr
    assert pp.f_roll * pp.m * G == pytest.approx(P.Croll, rel=1e-3)
    assert pp.drag_coefficient == pytest.approx(P.Cd, rel=2e-3)
    for name in ("m", "Iz", "lf", "lr", "drive_force_max", "drive_force_slope", "brake_gain"):
        assert getattr(cal, name) == pytest.approx(getattr(pp, name))
    assert PlantParams.matching(P, m=1500.0).m == 1500.0


@pytest.mark.parametrize("delta", [0.2, 0.45])
def test_a_stopped_car_with_its_wheels_turned_stays_put(delta):
    """A wheel at rest has no slip (slip angle taken in the wheel's frame): braked to a
    stop with the wheels turned, the car stays where it stopped. (The body-frame slip
    δ − atan(v_y / max(v_x, v_guard)) gives α = δ at rest, and the steered wheels' full
    cornering force pushed a parked car sideways at decimetres per second.)"""
    x = drive(DualTrackPlant(), 3.0, delta, 8.0, D=-0.4)
    assert x[30, 3] == pytest.approx(0.0, abs=0.02)  # stopped within 3 s
    rest = x[40:]  # the last 4 s
    moved = np.hypot(*(rest[-1, :2] - rest[0, :2]))
    assert moved < 0.01
    assert np.abs(rest[:, 4]).max() < 0.01 and np.abs(rest[:, 5]).max() < 0.01


@pytest.mark.parametrize("n_sub", [1, 7, 40])
def test_period_integrator_is_the_chain_of_compiled_steps_bit_for_bit(n_sub):
    """The chain compiled as one C loop gives the numbers of plant_integrator's MX chain
    of the compiled RK4 step, on random states, inputs, noise and disturbances."""
    from platoonmpc.codegen import Buffered
    from platoonmpc.vehicle.plant import period_integrator
    from platoonmpc.vehicle.plant_model import plant_integrator
    from platoonmpc.vehicle.plant_params import PlantParams

    p = PlantParams()
    ref, new = Buffered(plant_integrator(p, n_sub)), Buffered(period_integrator(p, n_sub))
    rng = np.random.default_rng(n_sub)
    for i in range(400):
        z = np.r_[rng.normal(0, 100, 2), rng.normal(0, 3), rng.uniform(-1, 40), rng.normal(),
                  rng.normal(0, 0.5), rng.normal(0, 0.1), rng.uniform(-1, 1), rng.normal(0, 3, 2)]
        u = np.r_[rng.uniform(-1.2, 1.2), rng.normal(0, 0.2)]
        w = rng.normal(0, 0.1, 3) * (i % 2)
        e = np.r_[rng.normal(0, 5, 2) * (i % 3 > 0), 1.0, rng.uniform(0.3, 1.0, 3)]
        assert np.array_equal(ref(z, u, w, e, 0.1 / n_sub)[0], new(z, u, w, e, 0.1 / n_sub)[0])


# ---------------------------------------------------------------------- RK4 step
def _stress_inputs():
    """(start 6-state, commands per 0.1-s period): full braking to rest while steering,
    a step steer at 40 m/s, a drive-off from rest at the steering stop (the stiff
    low-speed regime) and a pedal chatter."""
    rest, fast = [0.0, 0.0, 0.0, 25.0, 0.0, 0.0], [0.0, 0.0, 0.0, 40.0, 0.0, 0.0]
    yield rest, [[-1.0, 0.05]] * 40
    yield fast, [[0.3, 0.0]] * 3 + [[0.3, 0.05]] * 20
    yield [0.0] * 6, [[1.0, 0.5]] * 30
    yield [0.0, 0.0, 0.0, 3.0, 0.0, 0.0], [[(-1.0) ** k, 0.2 * (-1.0) ** (k // 3)] for k in range(30)]


def _period_errors(params, **kw):
    """Largest |z − z_ref| per internal state over single 0.1-s periods of the plant
    (``step=h``: at RK4 step h whatever its stiffness), each started from a 0.1-ms-step
    reference's state."""
    worst = np.zeros(10)
    for x0, commands in _stress_inputs():
        ref, car = DualTrackPlant(params, max_step=1e-4), DualTrackPlant(params)
        if "step" in kw:  # a step forced past the stiffness guard (what it guards against)
            car.sub_step = kw["step"]
        ref.reset(x0)
        for u in commands:
            z = ref.internal_state
            ref.step(u, 0.1)
            car._z = z
            car.step(u, 0.1)
            worst = np.maximum(worst, np.abs(car.internal_state - ref.internal_state))
    return worst


@pytest.mark.parametrize("mu", [1.0, 0.3])
def test_the_default_rk4_step_resolves_the_plant(mu):
    params = PlantParams().replace(front={"mu": mu}, rear={"mu": mu})
    car = DualTrackPlant(params)
    assert car.sub_step <= car.max_step == 5e-3
    err = _period_errors(params)
    # per period three orders below an RTK sensor's noise (2 cm, 0.05 m/s); measured
    # 2e-6 m and 3e-5 m/s at μ = 0.3 (4.9-ms step), 5e-7 m and 7e-6 m/s at the former
    # fixed 2.5-ms step; a step that made no difference would be no measurement
    assert err[:3].max() < 1e-5 and err[3:6].max() < 1e-4, err
    assert err.max() > 1e-12


def test_stiff_light_cars_get_a_shorter_step_and_stay_accurate():
    stiff = PlantParams(m=400.0, Iz=600.0).replace(
        front={"cornering_stiffness": 4e5}, rear={"cornering_stiffness": 4.6e5})
    default = DualTrackPlant()
    car = DualTrackPlant(stiff)
    # ρ grows with K_y / (m v_guard): several times the default car's
    assert car.sub_step < default.sub_step / 4
    err = _period_errors(stiff)
    assert err[:3].max() < 1e-5 and err[3:6].max() < 1e-4, err
    # the same car at the former fixed 2.5-ms step (ρ h ≈ 17): errors of mm/s (6e-3 m/s
    # measured), the tyres' saturation alone keeping them bounded
    coarse = _period_errors(stiff, step=2.5e-3)
    assert coarse[3:6].max() > 10 * 1e-4, coarse
