"""Runs of the ``reliability`` campaign that failed, kept as regression cases.

Each case is the campaign's spec with the axis values of the failed row (they are the
campaign's own parameters, so the run is the campaign's run exactly).
"""

from platoonmpc.campaign.axes import apply_axes
from platoonmpc.campaign.spec import load_spec
from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.simulator import simulate

def _run(values):
    spec = load_spec("reliability")
    run = apply_axes(spec.scenario, spec.config, spec.changes or None, values)
    res = simulate(run, progress=False)
    return run_metrics(res, run)


def test_gp_on_follower_on_a_noisy_radar_does_not_weave_out_of_its_lane():
    """5 cars, 74 % loss in 1 s bursts, radar noise 3.5x: the last car, in ACC from the
    start, planned full throttle to close its gap and, with the GP's lateral derivatives
    in its friction rows, a weave that relieved the braking facet of the linearised rows:
    186 lane-violation steps and 31 QP failures, off the road at 15 s. The friction rows
    now take only the longitudinal derivatives of the GP's a_x (mpc/stage.py)."""
    m = _run({"cars": 5, "seed": 1967055032, "gp": True, "loss": 0.7411915005698926,
              "burst_s": 1.0, "latency_s": 0.020470869613153864, "outage_start_s": 12.0,
              "mass_spread": 0.2, "tyre_spread": 0.15, "radar_noise": 3.5057956034510407})
    assert m["collisions"] == 0
    assert m["lane_violations"] == 0
    assert m["qp_failures"] == 0
    assert m["contouring_max_m"] < 0.5
