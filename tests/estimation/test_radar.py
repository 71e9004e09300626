"""The ACC radar (paper Section IV-B) on hand-built scenes, against a brute-force geometry,
finite differences of the range, and its noise statistics."""

import math

import numpy as np
import pytest

from platoonmpc.config import build
from platoonmpc.errors import ConfigError
from platoonmpc.estimation import Radar, RadarConfig, Target

L_E, W = 4.75, 1.8                     # ego (the paper car) [m]
EXACT = RadarConfig(sigma_range_m=0.0, sigma_range_rate_mps=0.0, sigma_azimuth_deg=0.0)


def car(x, y=0.0, phi=0.0, vx=0.0, vy=0.0, om=0.0, length=L_E, width=W):
    return Target((x, y, phi, vx, vy, om), length, width)


def radar(cfg=EXACT, seed=0):
    return Radar(cfg, seed, ego_length_m=L_E)


# ---------------------------------------------------------------------- hand-built scenes
def test_car_straight_ahead_range_is_cog_distance_minus_half_lengths():
    ego = (10.0, -3.0, 0.0, 20.0, 0.0, 0.0)
    ret = radar().measure(ego, [car(40.0, -3.0, vx=20.0, length=4.5)])
    assert ret.range_m == pytest.approx(30.0 - L_E / 2 - 4.5 / 2, abs=1e-12)
    assert ret.range_rate_mps == pytest.approx(0.0, abs=1e-12)
    assert ret.azimuth_rad == pytest.approx(0.0, abs=1e-12)


def test_rotated_scene_gives_the_same_range():
    """The geometry is frame-free: rotate ego and target together by 130°."""
    a = math.radians(130.0)
    ego = (0.0, 0.0, a, 20.0, 0.0, 0.0)
    tgt = car(30.0 * math.cos(a), 30.0 * math.sin(a), a, vx=15.0)
    ret = radar().measure(ego, [tgt])
    assert ret.range_m == pytest.approx(30.0 - L_E, abs=1e-9)
    assert ret.range_rate_mps == pytest.approx(-5.0, abs=1e-9)


def test_closing_at_5_mps_gives_range_rate_minus_5():
    ego = (0.0, 0.0, 0.0, 25.0, 0.0, 0.0)
    assert radar().measure(ego, [car(30.0, vx=20.0)]).range_rate_mps == \
        pytest.approx(-5.0, abs=1e-12)
    ego = (0.0, 0.0, 0.0, 15.0, 0.0, 0.0)      # opening
    assert radar().measure(ego, [car(30.0, vx=20.0)]).range_rate_mps == \
        pytest.approx(5.0, abs=1e-12)


def test_beyond_range_is_none_and_just_inside_is_seen():
    ego = (0.0, 0.0, 0.0, 20.0, 0.0, 0.0)
    edge = 150.0 + L_E                          # CoG distance where range = 150 m
    assert radar().measure(ego, [car(edge + 0.01)]) is None
    ret = radar().measure(ego, [car(edge - 0.01)])
    assert ret.range_m == pytest.approx(149.99, abs=1e-9)
    assert radar().measure(ego, [car(160.0 + L_E)]) is None


def test_behind_is_none():
    ego = (0.0, 0.0, 0.0, 20.0, 0.0, 0.0)
    assert radar().measure(ego, [car(-20.0)]) is None
    assert radar().measure(ego, []) is None


def test_outside_the_field_of_view_is_none():
    """50 m ahead, 12 m to the side (a wide in-path corridor isolates the cone): the
    nearest body corner is at 13.7° > 9° and beyond the 30 m near cone."""
    cfg = EXACT.replace(path_half_width_m=50.0)
    ego = (0.0, 0.0, 0.0, 20.0, 0.0, 0.0)
    tgt = car(50.0, 12.0)
    assert radar(cfg).measure(ego, [tgt]) is None
    assert radar(cfg.replace(fov_half_angle_deg=15.0)).measure(ego, [tgt]) is not None
    assert radar(cfg.replace(near_range_m=60.0)).measure(ego, [tgt]) is not None


def test_near_cone_sees_a_close_car_offset_to_the_side():
    """A predecessor 9 m (bumper to bumper) ahead and 3.5 m aside (mid lane change): its
    body spans 11–16° of azimuth, so only the wide near scan sees it; without a near cone
    it is lost."""
    cfg = EXACT.replace(path_half_width_m=5.0)
    ego = (0.0, 0.0, 0.0, 20.0, 0.0, 0.0)
    tgt = car(L_E + 9.0, 3.5)
    ret = radar(cfg).measure(ego, [tgt])
    assert ret is not None and abs(ret.azimuth_rad) > math.radians(9.0)
    assert radar(cfg.replace(near_range_m=0.0)).measure(ego, [tgt]) is None


def test_car_in_the_next_lane_on_a_straight_is_none():
    ego = (0.0, 0.0, 0.0, 20.0, 0.0, 0.0)
    for x in (8.0, 15.0, 30.0, 60.0, 120.0):
        assert radar().measure(ego, [car(x, 3.5)]) is None, x
        assert radar().measure(ego, [car(x, -3.5)]) is None, x
        # the same car off-centre in the ego's own lane is the target
        assert radar().measure(ego, [car(x, 1.0)]) is not None, x


def test_closer_car_occludes_a_farther_one_whatever_the_order():
    ego = (0.0, 0.0, 0.0, 20.0, 0.0, 0.0)
    near, far = car(20.0, vx=18.0), car(40.0, vx=25.0)
    for scene in ([near, far], [far, near]):
        ret = radar().measure(ego, scene)
        assert ret.range_m == pytest.approx(20.0 - L_E, abs=1e-12)
        assert ret.range_rate_mps == pytest.approx(-2.0, abs=1e-12)
    # a closer car in the neighbouring lane does not hide the in-path one
    ret = radar().measure(ego, [car(15.0, 3.5), far])
    assert ret.range_m == pytest.approx(40.0 - L_E, abs=1e-12)


def test_on_a_curve_the_yaw_rate_course_keeps_the_lane():
    """Ego on a circle of radius 100 m (ω = v/ρ); a car 30 m of arc ahead on the same
    circle is in path, one on the neighbouring lane's circle (ρ + 3.5 m) is not; with the
    yaw rate ignored (ω = 0) the in-lane car at 40 m of arc falls out of the straight
    corridor (its offset ≈ d²/2ρ = 8 m)."""
    rho, v = 100.0, 20.0
    ego = (0.0, -rho, 0.0, v, 0.0, v / rho)   # at the bottom of a circle centred at 0

    def on_circle(r, arc):
        th = -math.pi / 2 + arc / rho
        return car(r * math.cos(th), r * math.sin(th), th + math.pi / 2, vx=v)

    assert radar().measure(ego, [on_circle(rho, 30.0)]) is not None
    assert radar().measure(ego, [on_circle(rho - 3.5, 30.0)]) is None
    assert radar().measure(ego, [on_circle(rho + 3.5, 30.0)]) is None
    straight = (0.0, -rho, 0.0, v, 0.0, 0.0)
    assert radar().measure(straight, [on_circle(rho, 40.0)]) is None


# ---------------------------------------------------------------------- against brute force
def brute_range(ego, tgt, cfg, n=(1500, 600)):
    """Nearest sampled body point inside the union of the sectors (grid of ~3 mm)."""
    X, Y, phi = ego[:3]
    xs, ys = X + L_E / 2 * math.cos(phi), Y + L_E / 2 * math.sin(phi)
    Xt, Yt, pt = tgt.state[:3]
    u = np.linspace(-tgt.length_m / 2, tgt.length_m / 2, n[0])
    w = np.linspace(-tgt.width_m / 2, tgt.width_m / 2, n[1])
    U, V = np.meshgrid(u, w)
    px = Xt + U * math.cos(pt) - V * math.sin(pt) - xs
    py = Yt + U * math.sin(pt) + V * math.cos(pt) - ys
    x = px * math.cos(phi) + py * math.sin(phi)
    y = -px * math.sin(phi) + py * math.cos(phi)
    d, az = np.hypot(x, y), np.abs(np.arctan2(y, x))
    seen = ((az <= math.radians(cfg.fov_half_angle_deg)) & (d <= cfg.range_max_m)) | \
           ((az <= math.radians(cfg.near_fov_half_angle_deg)) & (d <= cfg.near_range_m))
    return float(d[seen].min()) if seen.any() else None


@pytest.mark.parametrize("x, y, psi", [
    (30.0, 0.0, 0.0), (25.0, 1.2, 0.3), (60.0, 8.5, -0.4), (40.0, -6.0, 1.2),
    (12.0, 6.0, 0.8), (9.0, -7.5, -0.2), (90.0, 13.0, 0.1), (70.0, 0.5, math.pi / 2),
])
def test_range_is_the_nearest_body_point_in_the_field_of_view(x, y, psi):
    """Targets straddling the cone edges too: the exact nearest point of body ∩ cone
    against a dense sampling of the body."""
    cfg = EXACT.replace(path_half_width_m=50.0)
    ego = (3.0, -2.0, 0.15, 20.0, 0.0, 0.0)
    c, s = math.cos(0.15), math.sin(0.15)
    tgt = car(3.0 + c * x - s * y, -2.0 + s * x + c * y, 0.15 + psi)
    ret = radar(cfg).measure(ego, [tgt])
    ref = brute_range(ego, tgt, cfg)
    if ref is None:
        assert ret is None
    else:
        assert ret is not None and ret.range_m == pytest.approx(ref, abs=4e-3)


def rigid_move(state, h):
    X, Y, phi, vx, vy, om = state
    return (X + h * (vx * math.cos(phi) - vy * math.sin(phi)),
            Y + h * (vx * math.sin(phi) + vy * math.cos(phi)), phi + h * om, vx, vy, om)


@pytest.mark.parametrize("ego, tgt", [
    ((0.0, 0.0, 0.05, 22.0, 0.4, 0.15), (28.0, 2.0, 0.3, 18.0, -0.3, -0.2)),
    ((5.0, 1.0, -0.1, 10.0, -0.2, -0.3), (20.0, -2.0, 0.4, 14.0, 0.5, 0.6)),
    ((0.0, 0.0, 0.0, 30.0, 0.0, 0.0), (18.0, 0.4, 0.0, 28.0, 0.0, 0.5)),
])
def test_range_rate_with_yaw_terms_is_the_derivative_of_the_range(ego, tgt):
    """Both bodies spinning and side-slipping: range rate against a central difference of
    the noise-free range under rigid-body motion (the envelope theorem)."""
    cfg = EXACT.replace(path_half_width_m=20.0)
    r = radar(cfg)
    ret = r.true_return(ego, [Target(tgt, 4.5, 1.8)])
    h = 1e-5
    rp = r.true_return(rigid_move(ego, h), [Target(rigid_move(tgt, h), 4.5, 1.8)])
    rm = r.true_return(rigid_move(ego, -h), [Target(rigid_move(tgt, -h), 4.5, 1.8)])
    fd = (rp.range_m - rm.range_m) / (2 * h)
    assert ret.range_rate_mps == pytest.approx(fd, abs=1e-5)
    # the yaw terms matter here: the CoG-velocity-only projection is measurably different
    assert abs(ret.range_rate_mps - (tgt[3] - ego[3])) > 1e-3 or tgt[5] == ego[5] == 0


# ---------------------------------------------------------------------- noise
def test_noise_statistics_match_the_configuration():
    cfg = RadarConfig(sigma_range_m=0.1, sigma_range_rate_mps=0.2, sigma_azimuth_deg=0.5,
                      range_bias_m=0.3, range_rate_bias_mps=-0.1, dropout_prob=0.1)
    r = Radar(cfg, seed=7, ego_length_m=L_E)
    ego, scene = (0.0, 0.0, 0.0, 20.0, 0.0, 0.0), [car(30.0, vx=15.0)]
    n = 20000
    rets = [r.measure(ego, scene) for _ in range(n)]
    got = np.array([(x.range_m, x.range_rate_mps, x.azimuth_rad) for x in rets if x])
    k = len(got)
    p = 0.1                                   # dropout fraction within 4 binomial σ
    assert abs((n - k) / n - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert r.dropouts == n - k and r.detections == k and r.calls == n
    truth = np.array([30.0 - L_E + 0.3, -5.0 - 0.1, 0.0])
    sig = np.array([0.1, 0.2, math.radians(0.5)])
    assert np.all(np.abs(got.mean(0) - truth) < 4 * sig / math.sqrt(k))
    # sample σ within 4 of its own standard errors σ/√(2k)
    assert np.all(np.abs(got.std(0, ddof=1) - sig) < 4 * sig / math.sqrt(2 * k))
    # the three noises are independent
    corr = np.corrcoef(got.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 4 / math.sqrt(k))


def test_seeded_and_independent_of_what_was_in_view():
    ego, scene = (0.0, 0.0, 0.0, 20.0, 0.0, 0.0), [car(30.0, vx=15.0)]
    cfg = RadarConfig()
    a = Radar(cfg, seed=3)
    b = Radar(cfg, seed=3)
    assert [a.measure(ego, scene) for _ in range(5)] == [b.measure(ego, scene) for _ in range(5)]
    c = Radar(cfg, seed=4)
    assert a.measure(ego, scene) != c.measure(ego, scene)
    # a call with nothing in view uses its draw: step k's noise is the same either way
    d, e = Radar(cfg, seed=11), Radar(cfg, seed=11)
    d.measure(ego, scene)
    assert e.measure(ego, []) is None
    assert d.measure(ego, scene) == e.measure(ego, scene)


def test_returns_are_plain_floats():
    ret = Radar(RadarConfig(), 0).measure((0.0, 0.0, 0.0, 20.0, 0.0, 0.0), [car(30.0)])
    assert all(type(v) is float for v in ret)


# ---------------------------------------------------------------------- configuration
@pytest.mark.parametrize("field, value", [
    ("range_max_m", -1.0), ("fov_half_angle_deg", 95.0), ("sigma_range_m", -0.1),
    ("sigma_range_rate_mps", -1.0), ("dropout_prob", 1.5), ("near_range_m", 200.0),
    ("near_fov_half_angle_deg", 5.0), ("path_half_width_m", 0.0), ("range_bias_m", 50.0),
])
def test_config_errors_name_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"RadarConfig\.{field}"):
        build(RadarConfig, {field: value})


def test_ego_length_is_checked():
    with pytest.raises(ValueError, match="ego_length_m"):
        Radar(RadarConfig(), 0, ego_length_m=0.0)


# ---------------------------------------------------------------------- nearest-first search
def plain_scan(r: Radar, ego, targets):
    """The first nearest in-path return over every target in order (no pruning)."""
    from platoonmpc.estimation.radar import _nearest_in_fov
    X, Y, phi, vx, vy, om = ego
    c, s = math.cos(phi), math.sin(phi)
    xs, ys = X + c * r.mount_x_m, Y + s * r.mount_x_m
    kappa = om / max(vx, r.cfg.course_min_speed_mps)
    best = None
    for k, tgt in enumerate(targets):
        dx, dy = tgt.state[0] - xs, tgt.state[1] - ys
        xc, yc = c * dx + s * dy, -s * dx + c * dy
        hl, hw = 0.5 * tgt.length_m, 0.5 * tgt.width_m
        dpsi = tgt.state[2] - phi
        if not r._in_path(xc, yc, dpsi, hl, hw, kappa):
            continue
        near = _nearest_in_fov(xc, yc, math.cos(dpsi), math.sin(dpsi), hl, hw, r._cones)
        if near is not None and (best is None or near[0] < best[0]):
            best = (near[0], k)
    return best


@pytest.mark.parametrize("seed", range(40))
def test_nearest_first_search_returns_the_plain_scans_target(seed):
    rng = np.random.default_rng(seed)
    r = radar()
    ego = (0.0, 0.0, rng.normal(0, 0.05), 20.0, 0.0, rng.normal(0, 0.02))
    n = int(rng.integers(1, 30))
    targets = [car(rng.uniform(-60, 200), rng.normal(0, 2.0), rng.normal(0, 0.1),
                   length=rng.uniform(3, 12), width=rng.uniform(1.5, 2.6)) for _ in range(n)]
    if seed % 4 == 0:  # two equally near cars: the first listed is reported
        targets.append(targets[0])
    want = plain_scan(r, ego, targets)
    got = r.true_return(ego, targets)
    assert (got is None) == (want is None)
    if got is not None:
        assert got.range_m == want[0]
        k = want[1]
        assert got == r.true_return(ego, [targets[k]])
