"""Campaign specs: validation errors name the field, axes expand deterministically, the
axes set what docs/campaign.md says, and a run's hash is its configuration's."""

import hashlib
import json

import pytest

from platoonmpc.campaign.spec import CampaignSpec, config_hash, load_spec, plan_runs
from platoonmpc.config import build
from platoonmpc.errors import ConfigError
from platoonmpc.sim.scenario import RunConfig


def _spec(**fields):
    data = {"name": "t", "scenario": "lossy-plf",
            "changes": {"scenario": {"duration_s": 1.0}}}
    data.update(fields)
    return build(CampaignSpec, data)


@pytest.mark.parametrize("fields, words", [
    ({"grid": {"laten": [0.1]}}, ["CampaignSpec.grid", "unknown axis 'laten'",
                                  "allowed axes", "latency_s"]),
    ({"grid": {"loss": [0.2, 1.5]}}, ["CampaignSpec.grid", "loss[1]", "1.5"]),
    ({"grid": {"gp": ["maybe"]}}, ["CampaignSpec.grid", "gp[0]"]),
    ({"grid": {"cars": []}}, ["CampaignSpec.grid", "cars: give at least one value"]),
    ({"grid": {"topology": ["ring"]}}, ["CampaignSpec.grid", "topology[0]", "plf"]),
    ({"sample": {"n": 0, "axes": {"loss": {"uniform": [0, 1]}}}}, ["CampaignSpec.sample.n"]),
    ({"sample": {"n": 2, "axes": {"loss": {"uniform": [0, 2]}}}},
     ["CampaignSpec.sample.axes", "loss.uniform[1]"]),
    ({"sample": {"n": 2, "axes": {"gp": {"uniform": [0, 1]}}}},
     ["CampaignSpec.sample.axes", "gp.uniform", "use choice"]),
    ({"sample": {"n": 2, "axes": {"loss": {"uniform": [0, 1], "choice": [0]}}}},
     ["CampaignSpec.sample.axes.loss", "exactly one of"]),
    ({"sample": {"n": 2, "axes": {"mu": {"loguniform": [0, 1]}}}},
     ["loguniform: lo must be > 0"]),
    ({"sample": {"n": 2, "axes": {"loss": {"uniform": [0, 1]}}}, "grid": {"loss": [0]}},
     ["both in grid and in sample.axes"]),
    ({"config": "x.json"}, ["exactly one of scenario", "config"]),
    ({"changes": {"plant": {}}}, ["CampaignSpec.changes", "unknown keys ['plant']"]),
    ({"name": "a b"}, ["CampaignSpec.name"]),
])
def test_bad_specs_name_the_field(fields, words):
    with pytest.raises(ConfigError) as exc:
        _spec(**fields)
    for w in words:
        assert w in str(exc.value)


def test_spec_files_yaml_and_json_and_their_errors(tmp_path):
    (tmp_path / "bad.yaml").write_text("name: x\ngrid: {a: [1, 2}\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not valid YAML \(line 2\)"):
        load_spec(tmp_path / "bad.yaml")
    (tmp_path / "s.json").write_text(json.dumps({"name": "j", "config": "sc.json",
                                                 "grid": {"seed": [1, 2]}}))
    assert load_spec(tmp_path / "s.json").config == str(tmp_path / "sc.json")
    (tmp_path / "u.yaml").write_text("name: u\nscenario: lossy-plf\ngrid: {speed: [1]}\n")
    with pytest.raises(ConfigError, match="u.yaml: CampaignSpec.grid: unknown axis 'speed'"):
        load_spec(tmp_path / "u.yaml")
    with pytest.raises(ConfigError, match="nor a bundled spec .*reliability.*smoke"):
        load_spec("no-such-campaign")


def test_bundled_specs_are_big_enough():
    smoke, rel = plan_runs(load_spec("smoke")), plan_runs(load_spec("reliability"))
    assert len(smoke) >= 8 and all(r.config.scenario.duration_s <= 5 for r in smoke)
    assert {r.config.scenario.n_cars for r in smoke} <= {2, 3}
    assert len(rel) >= 1000
    loss = [r.config.scenario.v2v.loss.mean_loss for r in rel]
    assert min(loss) < 0.01 and max(loss) > 0.99
    assert max(r.config.scenario.v2v.latency.mean_ms for r in rel) > 450
    assert {r.config.controller.gp.enabled for r in rel} == {False, True}
    assert {r.config.scenario.platoon.spread.mass for r in rel} == {0.2}


def test_grid_times_samples_in_a_fixed_order():
    spec = _spec(grid={"gp": [False, True], "cars": [2, 3, 4]},
                 sample={"n": 5, "seed": 3, "axes": {"loss": {"uniform": [0, 1]},
                                                      "seed": {"integers": [0, 10**6]}}})
    points = spec.points()
    assert len(points) == 5 * 6
    assert [(p["gp"], p["cars"]) for p in points[:6]] == [
        (False, 2), (False, 3), (False, 4), (True, 2), (True, 3), (True, 4)]
    assert len({p["loss"] for p in points}) == 5          # one draw per sample point
    again = _spec(grid={"gp": [False, True], "cars": [2, 3, 4]},
                  sample={"n": 5, "seed": 3, "axes": {"loss": {"uniform": [0, 1]},
                                                       "seed": {"integers": [0, 10**6]},
                                                       "latency_s": {"uniform": [0, .5]}}})
    # adding an axis leaves the other axes' draws alone
    assert [p["loss"] for p in again.points()] == [p["loss"] for p in points]
    runs = plan_runs(spec)
    assert [r.run_id for r in runs] == [r.run_id for r in plan_runs(spec)]
    assert len({r.run_id for r in runs}) == 30
    other = _spec(grid={"gp": [False, True], "cars": [2, 3, 4]},
                  sample={"n": 5, "seed": 4, "axes": {"loss": {"uniform": [0, 1]},
                                                       "seed": {"integers": [0, 10**6]}}})
    assert not {r.run_id for r in runs} & {r.run_id for r in plan_runs(other)}


def test_identical_points_are_one_run():
    spec = _spec(sample={"n": 6, "axes": {"gp": {"choice": [True]}}})
    assert len(spec.points()) == 6 and len(plan_runs(spec)) == 1


def test_config_hash_is_the_sha256_of_the_canonical_json():
    run = plan_runs(_spec(grid={"seed": [7]}))[0]
    text = json.dumps(run.config.model_dump(mode="json"), sort_keys=True,
                      separators=(",", ":"))
    assert run.config_hash == hashlib.sha256(text.encode()).hexdigest()
    assert run.run_id == run.config_hash[:16]
    replay = build(RunConfig, json.loads(json.dumps(run.config.model_dump(mode="json"))))
    assert config_hash(replay) == run.config_hash            # what the worker rebuilds


def test_axes_set_the_configuration():
    values = {"cars": 4, "topology": "pf", "duration_s": 2.0, "seed": 11, "gp": True,
              "loss": 0.3, "burst_s": 0.5, "latency_s": 0.25, "jitter_s": 0.01,
              "outage_start_s": 1.5, "outage_duration_s": 0.4, "mass_spread": 0.2,
              "tyre_spread": 0.1, "mu": 0.6, "controller_mu": 0.5, "radar_noise": 3.0}
    cfg = plan_runs(_spec(grid={k: [v] for k, v in values.items()}))[0].config
    sc, pl = cfg.scenario, cfg.scenario.platoon
    assert (pl.cars, pl.graph.topology, sc.duration_s, sc.seed) == (4, "pf", 2.0, 11)
    assert cfg.controller.gp.enabled and cfg.controller.limits.mu == 0.5
    loss = sc.v2v.loss
    assert loss.model == "gilbert_elliott" and loss.mean_bad_s == 0.5
    assert loss.mean_loss == pytest.approx(0.3)          # the channel's own stationary loss
    assert (sc.v2v.latency.mean_ms, sc.v2v.latency.jitter_ms) == (250.0, 10.0)
    assert sorted(o.car for o in sc.v2v.outages) == [0, 1, 2, 3]
    assert {(o.t_start_s, o.t_end_s) for o in sc.v2v.outages} == {(1.5, 1.9)}
    assert (pl.spread.mass, pl.spread.cornering, pl.spread.friction) == (0.2, 0.1, 0.0)
    from platoonmpc.estimation.radar import RadarConfig
    from platoonmpc.road.files import load_road
    from platoonmpc.vehicle import PlantParams
    from platoonmpc.vehicle.disturbance import Disturbance

    d = RadarConfig()
    assert pl.radar.sigma_range_m == pytest.approx(3 * d.sigma_range_m)
    assert pl.radar.sigma_range_rate_mps == pytest.approx(3 * d.sigma_range_rate_mps)
    assert pl.radar.sigma_azimuth_deg == pytest.approx(3 * d.sigma_azimuth_deg)
    road = load_road(sc.road)
    field = Disturbance(sc.disturbance.on_road(road), PlantParams())
    for lane in range(road.lanes):          # the plants' road friction, everywhere
        for x, y in road.lane_reference(lane).position([10.0, 1000.0, 2200.0]):
            assert field.mu_at(x, y) == 0.6
    bern = plan_runs(_spec(grid={"loss": [0.0, 0.4, 1.0]}))
    assert [r.config.scenario.v2v.loss.model for r in bern] == ["none", "bernoulli",
                                                                  "bernoulli"]
    assert [r.config.scenario.v2v.loss.mean_loss for r in bern] == [0.0, 0.4, 1.0]
    none = plan_runs(_spec(grid={"outage_start_s": [None]}))[0]
    assert none.config.scenario.v2v.outages == ()


def test_a_point_that_is_no_valid_run_names_the_run():
    with pytest.raises(ConfigError,
                       match=r"run 0 \{'radar_noise': 2.0\}: axis radar_noise: .*one car"):
        plan_runs(build(CampaignSpec, {"name": "x", "scenario": "single-cruise",
                                       "grid": {"radar_noise": [2.0]}}))
