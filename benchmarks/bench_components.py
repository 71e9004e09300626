"""Per-call cost of the loop's components outside the controller: the plant, the sensors,
the state estimator.

Run ``python benchmarks/bench_components.py [--calls 2000] [--json]`` from the repository
root. Each component is called in a tight loop after a warm-up (its compiled code built
and cached first); printed: median, p99 and max per call [µs]:

* ``DualTrackPlant.step`` over one 0.1 s control period (22 RK4 sub-steps for the default car), calm and
  with wind, turbulence, a gust and a low-friction patch;
* ``Sensors.measure`` with the default RTK-class sensors;
* ``StateEstimator.step`` on those readings of a dual-track drive through alternating
  curves (the 10 Hz fix one step late: an extra update at its epoch every step).

These figures were asserted in unit tests before; speed is measured here, the tests check
behaviour.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from platoonmpc import config
from platoonmpc.estimation.sensors import SensorConfig, Sensors
from platoonmpc.estimation.state import StateEstimator
from platoonmpc.vehicle import PAPER_CAR
from platoonmpc.vehicle.disturbance import DisturbanceConfig
from platoonmpc.vehicle.plant import DualTrackPlant

TS = 0.1
WARMUP = 50


def _stats(samples_s) -> dict:
    us = 1e6 * np.asarray(samples_s[WARMUP:], float)
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()), "calls": int(us.size)}


def _drive(t: float) -> np.ndarray:
    """A smooth drive through alternating curves (|a_y| ≲ 2 m/s² at 15–20 m/s)."""
    return np.array([0.05 + 0.2 * math.sin(0.2 * t), 0.04 * math.sin(0.3 * t)])


def bench_plant(calls: int, disturbed: bool) -> dict:
    dist = None
    if disturbed:
        dist = config.build(DisturbanceConfig, {
            "wind": {"speed_mps": 8.0, "direction_deg": 90.0, "turbulence_std_mps": 1.0,
                     "gusts": [{"at_xy": [0.0, 0.0], "gradient_m": 500.0}]},
            "patches": [{"polygon": [[-1e4, -1e4], [1e4, -1e4], [1e4, 1e4], [-1e4, 1e4]],
                         "mu": 0.5}]})
    car = DualTrackPlant(disturbance=dist, seed=1)
    car.reset([0, 0, 0, 20.0, 0, 0])
    ts = []
    for k in range(calls + WARMUP):
        t0 = time.perf_counter()
        car.step(_drive(k * TS), TS)
        ts.append(time.perf_counter() - t0)
    return _stats(ts)


def bench_sensing(calls: int) -> tuple[dict, dict]:
    scfg = SensorConfig()
    plant, sensors = DualTrackPlant(seed=0), Sensors(scfg, 0)
    x0 = np.array([0.0, 0.0, 0.0, 15.0, 0.0, 0.0])
    plant.reset(x0)
    data, ts_meas = [], []
    for k in range(1, calls + WARMUP + 1):
        u = _drive(k * TS)
        x = plant.step(u, TS)
        t0 = time.perf_counter()
        m = sensors.measure(k * TS, x)
        ts_meas.append(time.perf_counter() - t0)
        data.append((u, m))
    est = StateEstimator(PAPER_CAR, TS, None, scfg)
    est.reset(x0)
    ts_est = []
    for u, m in data:
        t0 = time.perf_counter()
        est.step(u, m)
        ts_est.append(time.perf_counter() - t0)
    return _stats(ts_meas), _stats(ts_est)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=2000, help="timed calls per component")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.calls < 10:
        ap.error("--calls must be ≥ 10")
    meas, est = bench_sensing(args.calls)
    rows = {"plant_step_calm": bench_plant(args.calls, False),
            "plant_step_disturbed": bench_plant(args.calls, True),
            "sensors_measure": meas, "estimator_step": est}
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for name, r in rows.items():
            print(f"{name:22s} median {r['median_us']:7.1f} µs  p99 {r['p99_us']:7.1f} µs  "
                  f"max {r['max_us']:7.1f} µs  ({r['calls']} calls)")
    return rows


if __name__ == "__main__":
    main()
