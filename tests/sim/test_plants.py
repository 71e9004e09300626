"""Third-party plants: by ``package.module:Class``, from the command line, checked."""

import json

import pytest

from platoonmpc.cli import main
from platoonmpc.errors import ConfigError
from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.plants import make_plant
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate


def test_a_plant_named_by_module_and_class_drives_a_platoon():
    run = load_run_config(scenario_file("plf-speed-change")).replace(
        scenario={"plant": "outside_plant:SoftCar", "duration_s": 4.0, "platoon": {"cars": 3}})
    res = simulate(run, progress=False)
    m = run_metrics(res, run)
    assert m["collisions"] == 0 and m["qp_failures"] == 0 and m["lane_violations"] == 0
    import outside_plant
    p = make_plant("outside_plant:SoftCar", 0)
    assert isinstance(p, outside_plant.SoftCar)


@pytest.mark.parametrize("scenario", ["single-cruise", "single-speed-change", "single-braking",
                                      "single-stop"])
def test_the_outside_car_drives_every_single_car_scenario_on_its_own_sensing(scenario):
    """The realism issue: a car the controller's model and GP do not know (brakes 20 %
    weaker, tyres 30 % softer) drives every single-car scenario on its RTK sensing, GP
    off, with no QP failure, lane or friction violation (GP on:
    tests/mpc/test_gp_trust_loops.py, where the GP trust test fires on it)."""
    run = load_run_config(scenario_file(scenario)).replace(
        scenario={"plant": "outside_plant:SoftCar"})
    assert run.scenario.sensing is not None and not run.controller.gp.enabled
    res = simulate(run, progress=False)
    m = run_metrics(res, run)
    assert m["qp_failures"] == 0 and m["lane_violations"] == 0
    assert m["friction_violations"] == 0 and m["nan_commands"] == 0


def test_unknown_or_broken_plants_name_the_field(tmp_path):
    base = json.loads(scenario_file("single-lap").read_text())
    for bad, match in (("nowhere_module:Car", "cannot import"), ("outside_plant:Nope", "no 'Nope'"),
                       ("warp_drive", "unknown plant")):
        base["scenario"]["plant"] = bad
        f = tmp_path / "s.json"
        f.write_text(json.dumps(base))
        with pytest.raises(ConfigError, match=f"plant.*{match}"):
            load_run_config(f)
    with pytest.raises(ConfigError, match="does not give a Plant"):
        make_plant("builtins:dict", 0)
    with pytest.raises(ConfigError, match="cannot build"):
        make_plant("json:dumps", 0)


def test_run_command_takes_a_plant(tmp_path, capsys):
    scen = json.loads(scenario_file("single-speed-change").read_text())
    scen["scenario"]["duration_s"] = 2.0
    f = tmp_path / "short.json"
    f.write_text(json.dumps(scen))
    out = tmp_path / "soft"
    assert main(["run", "--config", str(f), "--plant", "outside_plant:SoftCar", "--out",
                 str(out), "--json", "--quiet", "--no-figures"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["qp_failures"] == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["run"]["scenario"]["plant"] == "outside_plant:SoftCar"
    assert main(["run", "--config", str(f), "--plant", "warp_drive", "--out",
                 str(tmp_path / "x"), "--quiet"]) == 2
