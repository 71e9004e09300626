"""Faults on a real-time run over Zenoh on 127.0.0.1: a car process killed and restarted."""

import json
import signal
import subprocess

import pytest

from platoonmpc.api import resolve_run
from platoonmpc.net.launch import _reap, car_command
from platoonmpc.net.session import free_port
from platoonmpc.net.world import WorldProcess
from platoonmpc.sim.outcome import run_metrics

KILL_STEP, BACK_STEP = 25, 30
pytestmark = pytest.mark.alone  # real time: the restarted car must join within the run


def test_a_killed_car_is_noticed_its_follower_goes_acc_and_a_restart_rejoins(tmp_path):
    run = resolve_run("plf-speed-change", cars=3, duration_s=12.0)
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"run": run.model_dump(mode="json")}))
    ep = f"tcp/127.0.0.1:{free_port()}"
    cmd = [car_command(config, i, "faults", "realtime", [ep]) for i in range(3)]
    procs: list[subprocess.Popen] = []

    def start():
        procs.extend(subprocess.Popen(c, stdout=subprocess.DEVNULL) for c in cmd)

    def progress(done, steps):
        if done == KILL_STEP:
            procs[1].send_signal(signal.SIGKILL)
        elif done == BACK_STEP:  # the same id again
            procs.append(subprocess.Popen(cmd[1], stdout=subprocess.DEVNULL))

    world = WorldProcess(run, run_id="faults", mode="realtime", listen=[ep], join_s=120.0,
                         progress=progress)
    try:
        result, net = world.serve(on_open=start)
    finally:
        codes = _reap(procs, 30.0)
    assert codes == [0, -signal.SIGKILL, 0, 0]  # survivors and the restarted car: clean
    t_kill = KILL_STEP * run.controller.Ts
    acc = [tr for tr in result.transitions if tr["car"] == 2 and tr["to"] == "acc"]
    assert acc and t_kill < acc[0]["t"] <= t_kill + 1.0 + 1e-9
    events = net["net"]["events"]
    assert {"t": pytest.approx(t_kill, abs=0.3), "car": 1, "event": "gone"} in events
    assert any(e["car"] == 1 and e["event"] == "rejoined" for e in events)
    absent = net["net"]["steps_absent_per_car"]
    steps = result.logs[0]["t"].size
    assert absent[0] == absent[2] == 0 and 0 < absent[1] < steps - BACK_STEP
    assert 1 not in net["net"]["cars_without_final"]  # the new incarnation reported
    assert run_metrics(result, run)["collisions"] == 0
