"""String stability through noise: the undisturbed twin and the manoeuvre's ratio."""

import numpy as np
import pytest

from platoonmpc.errors import ConfigError
from platoonmpc.sim.platoon_metrics import platoon_metrics, spacing_errors, string_stability_ratio
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate
from platoonmpc.sim.string_stability import manoeuvre_response, undisturbed

D0 = 14.0


def _logs(errors: np.ndarray, v: float = 20.0, dt: float = 0.1) -> list[dict]:
    """Per-car logs whose progress gives the spacing errors ``errors`` (followers × T)."""
    T = errors.shape[1]
    s = [v * dt * np.arange(T) + 100.0]
    for e in errors:
        s.append(s[-1] - D0 - e)
    return [{"s": si} for si in s]


def test_spacing_errors_and_ratio_closed_form():
    pulse = np.exp(-0.5 * ((np.arange(300) - 100) / 15.0) ** 2)
    e = np.array([0.3 * pulse, 0.15 * pulse, 0.03 * pulse])
    logs = _logs(e)
    np.testing.assert_allclose(spacing_errors(logs, D0), e, atol=1e-12)
    assert string_stability_ratio(e) == pytest.approx(0.5)     # max(0.5, 0.2)
    assert string_stability_ratio(e[:1]) is None                # one follower: no pair
    assert string_stability_ratio(np.zeros((3, 10))) is None    # nothing to amplify
    # platoon_metrics reports the same ratio
    logs_full = [dict(lg, t=np.arange(300) * 0.1, X=lg["s"], Y=0 * lg["s"], phi=0 * lg["s"],
                      vx=0 * lg["s"] + 20.0) for lg in logs]
    m = platoon_metrics(logs_full, [(4.6, 1.8)] * 4, D0, 8.0, 0.1)
    assert m["string_stability_ratio"] == pytest.approx(0.5)


def test_a_shared_noise_floor_cancels_against_the_twin():
    """e_i = g^i p + n_i with the same n_i in the twin: the twin's difference gives g
    exactly, while the plain ratio of the noisy errors exceeds 1 (the floor accumulates)."""
    rng = np.random.default_rng(1)
    T = 600
    pulse = np.exp(-0.5 * ((np.arange(T) - 150) / 20.0) ** 2)
    g = 0.4
    n = rng.normal(0.0, 0.03, (4, T))
    for i in range(1, 4):           # each gap's noise passes on down the string, and adds
        n[i] += 0.8 * n[i - 1]
    e = np.array([0.2 * g**i * pulse for i in range(4)]) + n
    out = manoeuvre_response(_logs(e), _logs(n), D0)
    assert out["string_stability_ratio_manoeuvre"] == pytest.approx(g, rel=1e-9)
    assert out["string_stability_ratio"] > 1.0
    np.testing.assert_allclose(out["twin_spacing_error_rms_m"],
                               np.sqrt(np.mean(n**2, axis=1)), rtol=1e-9)
    with pytest.raises(ValueError, match="shape"):
        manoeuvre_response(_logs(e), _logs(n[:, :-1]), D0)


def test_the_twin_is_the_run_without_the_manoeuvre():
    run = load_run_config(scenario_file("plf-stop-and-go"))
    twin = undisturbed(run)
    sp = twin.scenario.speed
    assert sp.v0 == sp.v1 == run.scenario.speed.v0 and sp.steps == () and sp.stop is None
    assert twin.scenario.seed == run.scenario.seed and twin.controller == run.controller
    assert twin.scenario.sensing == run.scenario.sensing
    assert twin.scenario.model_dump(exclude={"speed"}) == run.scenario.model_dump(exclude={"speed"})
    lc = undisturbed(load_run_config(scenario_file("plf-lane-change")))
    assert lc.scenario.lane_change is None
    with pytest.raises(ConfigError, match="no manoeuvre"):
        undisturbed(lc)
    with pytest.raises(ConfigError, match="at least 3 cars"):
        undisturbed(load_run_config(scenario_file("single-braking")))


def test_knowing_the_states_the_twin_ratio_is_the_plain_ratio():
    """Ideal sensing: the twin carries only what the road's geometry does to the gaps
    (a few mm), and the manoeuvre's ratio agrees with the plain one (0.41 both, seed 0)."""
    run = load_run_config(scenario_file("plf-speed-change")).replace(
        scenario={"sensing": None, "platoon": {"cars": 4}, "duration_s": 40.0})
    res, twin = simulate(run, progress=False), simulate(undisturbed(run), progress=False)
    out = manoeuvre_response(res.logs, twin.logs, D0)
    assert out["string_stability_ratio"] < 1.0
    assert out["string_stability_ratio_manoeuvre"] == pytest.approx(
        out["string_stability_ratio"], abs=0.05)
    assert max(out["twin_spacing_error_rms_m"]) < 0.5 * out["spacing_error_rms_m"][0]


@pytest.mark.parametrize("quick", [False, True])
def test_the_reports_twin_run_is_the_undisturbed_twin(quick):
    from platoonmpc.report.suite import plan

    specs = {s.key: s for s in plan(quick=quick)}
    for sfx in ("", "-gp"):
        run, twin = specs["plf-speed-change" + sfx].resolve(), specs["plf-speed-change-none" + sfx]
        assert twin.resolve() == undisturbed(run)


def test_run_twin_adds_string_stability_to_metrics(tmp_path, capsys):
    import json

    from platoonmpc.cli import main

    out = tmp_path / "run"
    assert main(["run", "plf-speed-change", "--cars", "3", "--twin", "--json", "--quiet",
                 "--no-figures", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    saved = json.loads((out / "metrics.json").read_text())
    ss = saved["string_stability"]
    assert printed["string_stability"] == ss
    assert ss["string_stability_ratio_manoeuvre"] < 1.0
    assert ss["string_stability_ratio"] == saved["string_stability_ratio"]
    assert ss["twin"]["speed"]["steps"] == [] and ss["twin"]["seed"] == saved_seed(out)
    # two cars: one follower, no ratio; exit 2 with the field named, before any run
    assert main(["run", "plf-lane-change", "--cars", "2", "--twin", "--out",
                 str(tmp_path / "x")]) == 2
    assert "scenario.platoon.cars" in capsys.readouterr().err
    assert not (tmp_path / "x" / "metrics.json").exists()


def saved_seed(out):
    import json

    return json.loads((out / "config.json").read_text())["run"]["scenario"]["seed"]
