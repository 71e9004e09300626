"""Platoon benchmark: the whole loop (plants, cars, messages, metrics) for N cars.

Shared by ``platoonmpc bench --platoon`` and ``benchmarks/bench_platoon.py``. For each N
the ``plf-speed-change`` scenario runs with N cars (PLF graph, leader 22 → 15 m/s at
10 s) in this process; reported: the real-time factor of the loop (simulated seconds
per wall second, plants, V2V encoding/decoding, reconstruction and logging included;
the metrics computed afterwards are timed separately; also per CPU second of this
process, which a busy machine does not inflate), every car's controller step
(median / p99 after the first ``WARMUP_STEPS`` steps, pooled over the cars), the wall
cost per car and step, and the followers' step while the rear-end rows are active.

A shared host's speed drifts (on the 2-core VM of the README by up to 2× within a
minute, idle or not): every row is bracketed by :func:`host_probe_ms`, a fixed workload
of the loop's kind (Python floats, small NumPy arrays, a dict), so that a slow run can be
told from a slow host. The probe is reported, never used to correct a factor.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from .outcome import run_metrics
from .scenario import load_run_config, scenario_file
from .simulator import simulate

CARS = (5, 10, 20, 50, 100)
SCENARIO = "plf-speed-change"
WARMUP_STEPS = 5
QUICK_DURATION_S = 3.0


_PROBE_ARRAY = np.linspace(0.0, 1.0, 41)


def _probe_workload() -> float:
    acc, d = 0.0, {}
    for i in range(400):
        b = _PROBE_ARRAY * (1.0 + 1e-3 * i)
        acc += float(b[i % 41]) + math.sin(acc * 1e-3)
        d[i & 15] = acc
    return acc


def host_probe_ms(reps: int = 7) -> float:
    """Wall time [ms] of a fixed workload like the loop's Python (the fastest of ``reps``:
    ≈ 0.3 ms on the README's VM in its fast phases, ≈ 0.5 in its slow ones).

    Measured on that VM around 12 interleaved 5-car rows: the rows' real-time factor
    times the probe stayed within 16.2–19.9 while both moved by ≈ 1.5×, so a row's
    factor and the probe around it move together."""
    best = math.inf
    for _ in range(int(reps)):
        t0 = time.perf_counter()
        _probe_workload()
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def pin_to_one_core() -> int | None:
    """Run this process on one core (the benchmark's "one core"); the core, or None."""
    try:
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return core
    except (AttributeError, OSError):
        return None


def bench_platoon_row(cars: int, duration_s: float, gp: bool = False,
                      sensing: bool = False) -> dict:
    """One row: ``cars``, ``realtime_factor``, ``step_ms_median``, ``step_ms_p99`` and more
    (``sensing``: every car on RTK-class sensors and its EKF; ``step_with_estimator_ms_*``
    then add the estimator's step to the controller's)."""
    run = load_run_config(scenario_file(SCENARIO)).replace(
        scenario={"duration_s": duration_s, "platoon": {"cars": cars},
                  "sensing": {} if sensing else None},
        controller={"gp": {"enabled": gp}})
    probe_before = host_probe_ms()
    t0 = time.perf_counter()
    res = simulate(run, progress=False)
    setup_s = time.perf_counter() - t0 - res.wall_s
    probe_ms = 0.5 * (probe_before + host_probe_ms())
    t1 = time.perf_counter()
    m = run_metrics(res, run)
    metrics_s = time.perf_counter() - t1
    sl = slice(WARMUP_STEPS, None)
    steps = np.concatenate([lg["step_ms"][sl] for lg in res.logs])
    with_est = np.concatenate([lg["step_ms"][sl] + lg["est_ms"][sl] for lg in res.logs])
    following = np.concatenate([lg["step_ms"][sl][lg["s_front"][sl] == lg["s_front"][sl]]
                                for lg in res.logs[1:]]) if cars > 1 else np.array([])
    n_steps = res.logs[0]["t"].size
    return {"cars": cars, "realtime_factor": res.sim_s / res.wall_s,
            "realtime_factor_cpu": res.sim_s / res.cpu_s if res.cpu_s > 0 else None,
            "loop_cpu_ms_per_car_step": 1e3 * res.cpu_s / (n_steps * cars),
            "step_ms_median": float(np.median(steps)),
            "step_ms_p99": float(np.percentile(steps, 99)),
            "step_with_estimator_ms_median": float(np.median(with_est)),
            "step_with_estimator_ms_p99": float(np.percentile(with_est, 99)),
            "sensing": sensing,
            "following_step_ms_median": float(np.median(following)) if following.size else None,
            "following_step_ms_p99": float(np.percentile(following, 99)) if following.size else None,
            "loop_ms_per_car_step": 1e3 * res.wall_s / (n_steps * cars),
            "sim_s": res.sim_s, "wall_s": res.wall_s, "setup_s": setup_s,
            "metrics_s": metrics_s, "host_probe_ms": probe_ms, "collisions": m["collisions"],
            "qp_failures": m["qp_failures"], "gp": gp}


def run_bench_platoon(cars=CARS, quick: bool = False, duration_s: float = 60.0,
                      gp: bool = False, sensing: bool = False, repeat: int = 1) -> dict:
    """Rows for each N in ``cars`` (``quick``: 3 s of simulated time each).

    ``repeat`` > 1 runs every row that many times, interleaved (all sizes once, then
    again), so that a shared host's drift falls on every size alike: each row is then the
    run with the median real-time factor, with every run's factor in
    ``realtime_factor_runs`` and the best in ``realtime_factor_best``; the cost per car and
    step relative to the first size is taken within each round (``per_car_cost_vs_first``
    and ``per_car_cpu_vs_first`` the medians over the rounds, each round's in ``…_runs``).
    Every run's :func:`host_probe_ms` is in ``host_probe_ms_runs`` and, as the host's
    relative speed (the fastest probe of all runs over the run's: 1 at the host's best,
    0.5 at half its speed), in ``host_speed_runs``.
    """
    if not 1 <= int(repeat) <= 20:
        raise ValueError(f"repeat must be in 1..20, got {repeat!r}")
    dur = QUICK_DURATION_S if quick else duration_s
    rounds = [[bench_platoon_row(n, dur, gp, sensing) for n in cars] for _ in range(int(repeat))]
    for rows in rounds:
        base, base_cpu = rows[0]["loop_ms_per_car_step"], rows[0]["loop_cpu_ms_per_car_step"]
        for r in rows:
            r["per_car_cost_vs_first"] = r["loop_ms_per_car_step"] / base
            r["per_car_cpu_vs_first"] = r["loop_cpu_ms_per_car_step"] / base_cpu
    fastest = min(r["host_probe_ms"] for rnd in rounds for r in rnd)
    rows = []
    for k in range(len(cars)):
        runs = sorted((rnd[k] for rnd in rounds), key=lambda r: r["realtime_factor"])
        row = dict(runs[(len(runs) - 1) // 2])  # the median run (the lower one of two)
        if repeat > 1:
            row["realtime_factor_runs"] = [rnd[k]["realtime_factor"] for rnd in rounds]
            row["realtime_factor_best"] = runs[-1]["realtime_factor"]
            row["host_probe_ms_runs"] = [rnd[k]["host_probe_ms"] for rnd in rounds]
            row["host_speed_runs"] = [fastest / p for p in row["host_probe_ms_runs"]]
            for key in ("per_car_cost_vs_first", "per_car_cpu_vs_first"):
                vals = [rnd[k][key] for rnd in rounds]
                row[f"{key}_runs"] = vals
                row[key] = float(np.median(vals))
        rows.append(row)
    note = (f"{SCENARIO}, {dur:g} s simulated per row, one process; first {WARMUP_STEPS} "
            "steps of each car dropped from the step statistics")
    if repeat > 1:
        note += (f"; {repeat} interleaved rounds: each row the median run, the ratios to "
                 "the first size the medians of the rounds'")
    return {"platoon": rows, "scenario": SCENARIO, "duration_s": dur, "repeat": int(repeat),
            "note": note}


def format_platoon(res: dict) -> str:
    """Plain-text table of :func:`run_bench_platoon` (with rounds, the best run's factor
    too, and a line per size: every round's factor @ the host's relative speed)."""
    best = res.get("repeat", 1) > 1
    lines = [f"{'cars':>5s} {'RT factor':>10s} " + (f"{'RT best':>8s} " if best else "")
             + f"{'RT (CPU)':>9s} {'step med':>9s} {'step p99':>9s} "
             f"{'follow med':>10s} {'follow p99':>10s} {'loop ms/car-step':>17s} "
             f"{'CPU ms/car-step':>16s} {'vs first':>8s}"]
    for r in res["platoon"]:
        f_med = r["following_step_ms_median"]
        f_p99 = r["following_step_ms_p99"]
        lines.append(f"{r['cars']:5d} {r['realtime_factor']:10.1f} "
                     + (f"{r['realtime_factor_best']:8.1f} " if best else "")
                     + f"{r['realtime_factor_cpu']:9.1f} {r['step_ms_median']:9.3f} "
                     f"{r['step_ms_p99']:9.3f} {f_med or float('nan'):10.3f} "
                     f"{f_p99 or float('nan'):10.3f} {r['loop_ms_per_car_step']:17.3f} "
                     f"{r['loop_cpu_ms_per_car_step']:16.3f} {r['per_car_cpu_vs_first']:8.2f}")
    for r in res["platoon"] if best else ():
        lines.append(f"{r['cars']:5d} cars, every round's RT factor @ host speed: " + " ".join(
            f"{f:.1f}@{h:.2f}" for f, h in zip(r["realtime_factor_runs"], r["host_speed_runs"])))
    lines.append(res["note"])
    return "\n".join(lines)
