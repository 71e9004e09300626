"""A Ctrl-C during a closed loop's last step is not lost (:mod:`platoonmpc.interrupt`):
the simulator's run ends as stopped, with every step done, and a loop that never looked
again ends its scope with KeyboardInterrupt instead of letting the program carry on to
its end (the bench once exited 0 on a Ctrl-C)."""

from __future__ import annotations

import signal

import pytest

from platoonmpc.interrupt import Interrupted, graceful_sigint, step_boundary
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate


def test_a_request_in_the_last_step_stops_the_run_with_all_its_steps():
    run = load_run_config(scenario_file("single-braking")).replace(scenario={"duration_s": 0.5})

    def progress(done, total):
        if done == total:  # inside the last step, after its stop() check
            signal.raise_signal(signal.SIGINT)

    with graceful_sigint(), pytest.raises(Interrupted) as err:
        simulate(run, progress=progress)
    res = err.value.result
    assert res is not None and res.interrupted and res.logs[0]["t"].size == 5


def test_a_request_the_loop_never_saw_ends_its_scope():
    with graceful_sigint():
        with pytest.raises(KeyboardInterrupt):
            with step_boundary() as stop:
                for k in range(3):
                    assert not stop()
                signal.raise_signal(signal.SIGINT)  # after the last check
        with step_boundary() as stop:  # a request seen by the loop: the loop's to handle
            signal.raise_signal(signal.SIGINT)
            assert stop()
    with step_boundary() as stop:  # outside graceful_sigint: nothing changes
        assert not stop()
