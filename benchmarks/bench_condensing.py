"""Micro-benchmark of the compiled condensing (``CondensedBuilder._cond_eval``) and stage map.

Run ``python benchmarks/bench_condensing.py [--reps N]`` from the repository root. Builds
the ``single-lap`` controller (DAQP back-end), runs a few closed-loop steps on a plant so
the stage data is realistic, then times ``_stage_eval`` and ``_cond_eval`` ``--reps``
times each (batches of 200 calls), then single calls, hot and after evicting the caches
(as inside a closed-loop step), and prints medians / p10 / p90 in µs and the machine load.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from platoonmpc.mpc import Context
from platoonmpc.mpc.controller import MpccController
from platoonmpc.road.centerline import Centerline
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.vehicle import PAPER_CAR
from platoonmpc.vehicle.plant import DualTrackPlant


def setup() -> MpccController:
    run = load_run_config(scenario_file("single-lap"))
    run = run.replace(controller={"qp": {"backend": "daqp"}})
    cfg = run.controller
    t0 = time.perf_counter()
    ctrl = MpccController(PAPER_CAR, cfg)
    print(f"controller setup {time.perf_counter() - t0:.2f} s")
    arc = Centerline(np.c_[300 * np.sin(np.linspace(0, np.pi, 80)),
                           300 * (1 - np.cos(np.linspace(0, np.pi, 80)))],
                     left_width=1.8, right_width=1.8)
    plant = DualTrackPlant()
    plant.reset([0.0, 0.5, 0.0, 25.0, 0.0, 0.0])
    for k in range(10):
        ctx = Context(arc, 25.0 * cfg.Ts * (k + 1 + np.arange(cfg.N + 1)))
        res = ctrl.step(plant.state, k * cfg.Ts, ctx)
        plant.step(res.command, cfg.Ts)
    return ctrl


def timeit(fn, reps: int, batch: int = 200) -> np.ndarray:
    """Per-call µs of ``reps`` calls, as the mean of each batch of ``batch`` calls."""
    out = []
    for _ in range(max(1, reps // batch)):
        t0 = time.perf_counter_ns()
        for _ in range(batch):
            fn()
        out.append((time.perf_counter_ns() - t0) / batch / 1e3)
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20000)
    args = ap.parse_args()
    ctrl = setup()
    c = ctrl.condenser
    single = []
    for _ in range(2000):  # single-call timings (include the timer's ≈ 0.1 µs)
        t0 = time.perf_counter_ns()
        c._cond_eval()
        single.append((time.perf_counter_ns() - t0) / 1e3)
    junk = np.zeros(1 << 21)  # 16 MB: rewriting it evicts the caches (as the rest of a step does)
    cold = []
    for _ in range(300):
        junk += 1.0
        t0 = time.perf_counter_ns()
        c._cond_eval()
        cold.append((time.perf_counter_ns() - t0) / 1e3)
    rows = {"condensing (_cond_eval)": timeit(c._cond_eval, args.reps),
            "stage map (_stage_eval)": timeit(c._stage_eval, args.reps),
            "condensing, single calls": np.array(single),
            "condensing, cold caches": np.array(cold)}
    print(f"load {os.getloadavg()[0]:.2f}")
    print(f"{'part':28s} {'median':>8s} {'p10':>8s} {'p90':>8s}   [µs]")
    for name, v in rows.items():
        print(f"{name:28s} {np.median(v):8.1f} {np.percentile(v, 10):8.1f} {np.percentile(v, 90):8.1f}")


if __name__ == "__main__":
    main()
