"""metrics.json's nan_commands: steps × cars whose command D or delta is not finite."""

import math

import numpy as np

import platoonmpc
from platoonmpc.sim.outcome import run_metrics


def _count(logs):  # the independent count: element by element
    return sum(1 for lg in logs for d, a in zip(lg["D"], lg["delta"])
               if not (math.isfinite(d) and math.isfinite(a)))


def test_nan_commands_counts_injected_non_finite_commands():
    run = platoonmpc.run("lossy-plf", cars=2, duration_s=1.0)
    assert run.metrics["nan_commands"] == 0
    res = run.result
    res.logs[0]["D"][[1, 3]] = np.nan          # two steps of the leader
    res.logs[1]["delta"][3] = np.inf            # one of the follower's
    res.logs[1]["D"][3] = np.nan                # the same step: still one step
    res.logs[1]["delta"][5] = -np.inf
    assert _count(res.logs) == 4
    assert run_metrics(res, run.config)["nan_commands"] == 4


def test_nan_commands_of_one_car():
    run = platoonmpc.run("single-cruise", duration_s=0.5)
    res = run.result
    res.logs[0]["delta"][2] = np.nan
    assert run_metrics(res, run.config)["nan_commands"] == _count(res.logs) == 1
