"""Communication-aware operation (GDU) in closed loop: the scenarios of the issue.

Checked by numbers: the paper's ACC claim (Fig. 5: collision-free, a larger overshoot
toward the rear than in PLF), the supervisor's transitions through an outage, safety on
a lossy channel, at an outage during emergency braking and under a spoofed sender.
"""

import numpy as np
import pytest

from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate


def _run(name, **scenario):
    run = load_run_config(scenario_file(name))
    if scenario:
        run = run.replace(scenario=scenario)
    res = simulate(run, progress=False)
    return res, run_metrics(res, run)


def _safe(m):
    assert m["collisions"] == 0
    assert m["lane_violations"] == 0
    assert m["qp_failures"] == 0
    assert m["min_gap_cog_m"] >= m["d_safe_m"]


def test_acc_is_collision_free_with_a_larger_overshoot_toward_the_rear(simulate_once):
    _, acc = _run("acc-speed-change")
    run = load_run_config(scenario_file("plf-speed-change"))  # test_plf_scenarios' GP-off run
    plf = run_metrics(simulate_once(run), run)
    _safe(acc)
    over = acc["speed_overshoot_mps"]
    assert over[-1] > over[0] and over[2] > over[0] and over[-1] > 2 * over[0]
    assert over[-1] > plf["speed_overshoot_mps"][-1]
    assert all(v == ["acc"] for v in acc["regimes_visited"][1:])


def test_comm_outage_goes_down_and_back_up_with_a_continuous_gap_reference():
    res, m = _run("comm-outage")
    _safe(m)
    for car in (3, 4):  # car 3's links fail; car 4 loses its predecessor's link
        assert m["regimes_visited"][car] == ["operational", "degraded", "acc", "operational"]
    assert m["final_regime"] == ["operational"] * 5
    # no jump (a 22 m policy change is blended): per step the gap moves by at most the
    # blend's ṙ_max T_s plus the time-headway feedback h |Δv| of the car's own speed, the
    # one it acts on: its estimate (true v_x plus the logged estimation error)
    for car in (1, 2, 3, 4):
        lg = res.logs[car]
        gap, v = lg["gap_ref"], lg["vx"] + lg["est_err_vx_mps"]
        assert np.all(np.abs(np.diff(gap)) <= 2.0 * 0.1 + 1.2 * np.abs(np.diff(v)) + 1e-6)
    assert all(tr["car"] in (3, 4) for tr in m["transitions"])


def test_lossy_channel_stays_safe():
    _, m = _run("lossy-plf")
    _safe(m)
    assert 0.6 < m["v2v"]["delivered"] / m["v2v"]["sent"] < 0.8  # ≈ 30 % lost


def test_spoofed_messages_are_rejected_and_the_link_downgraded(monkeypatch):
    from platoonmpc.platoon.car import Car

    rejected_used, rejected = [], []
    reconstruct = Car._reconstruct

    def watched(self, t, fresh, *args):
        sent = dict(fresh)
        heard = reconstruct(self, t, fresh, *args)
        for j, msg in sent.items():
            if j not in fresh:  # rejected at the radar check this step
                rejected.append(j)
                if j in heard and heard[j].seq == msg.seq:
                    rejected_used.append((t, self.id, j))
        return heard

    monkeypatch.setattr(Car, "_reconstruct", watched)
    _, m = _run("spoofed-v2v")
    # a plan that failed the radar check feeds nothing, not even in the step it came
    # (eq. (2), the front bound and the formation offset get the last accepted plan)
    assert len(rejected) > 100 and rejected_used == []
    _safe(m)
    assert m["plausibility_rejections"].get("radar", 0) > 100
    assert "acc" in m["regimes_visited"][3]            # the spoofer's follower
    assert m["regimes_visited"][1] == ["operational"]  # cars ahead are untouched


@pytest.mark.parametrize("seed", [0, 3])
@pytest.mark.parametrize("gp", [False, True], ids=["gp-off", "gp-on"])
def test_emergency_braking_with_every_link_lost_at_its_onset_stays_safe(seed, gp):
    """outage-braking: the leader brakes 30 → 6 m/s at 6 m/s² in the curve and every V2V
    link is lost at that instant; the followers brake on radar and their predecessor
    filters alone. No collision, no car out of its lane, no failed QP, every gap above
    d_safe (the issue's criteria), GP off and on, and every follower ends in ACC."""
    run = load_run_config(scenario_file("outage-braking")).replace(
        scenario={"seed": seed}, controller={"gp": {"enabled": gp}})
    res = simulate(run, progress=False)
    m = run_metrics(res, run)
    _safe(m)
    assert m["final_regime"] == ["operational"] + ["acc"] * 4
    v_end = [float(lg["vx"][-1]) for lg in res.logs]
    assert all(abs(v - 6.0) < 1.0 for v in v_end)  # the platoon rolls on at 6 m/s
