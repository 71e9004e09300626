"""Controller speed benchmark: closed loops per QP back-end, timing percentiles.

Shared by ``platoonmpc bench`` and ``benchmarks/bench_controller.py``. Each back-end runs
the same closed loop (scenario on the dual-track plant) and reports the whole controller
step, the back-end call (wall, including data transfer) and the QP build, as median /
p99 / max [ms], plus the contouring RMS [m] of the run.
"""

from __future__ import annotations

import numpy as np

from ..sim.runner import run_single
from ..sim.scenario import load_run_config, scenario_file

BACKENDS = ("daqp", "hpipm", "osqp")
WARMUP_STEPS = 5  # first steps include one-off setup (solver allocation, caches)


def _stats(v: np.ndarray) -> dict:
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)), "max": float(np.max(v))}


def bench_backend(backend: str, scenario: str, duration_s: float | None) -> dict:
    """Closed loop of ``scenario`` with QP back-end ``backend``; timing and tracking."""
    run = load_run_config(scenario_file(scenario))
    changes = {"qp": {"backend": backend, "max_iter": 1000 if backend == "osqp" else 200}}
    run = run.replace(controller=changes)
    if duration_s is not None:
        run = run.replace(scenario={"duration_s": duration_s})
    log, counters = run_single(run, progress=False)
    sl = slice(WARMUP_STEPS, None)
    out = {"scenario": scenario, "steps": int(log["t"].size),
           "step_ms": _stats(log["step_ms"][sl]), "qp_ms": _stats(log["qp_ms"][sl]),
           "build_ms": _stats(log["build_ms"][sl]),
           "qp_iter_median": float(np.median(log["qp_iter"][sl])),
           "contouring_rms_m": float(np.sqrt(np.mean(log["e_c"] ** 2))),
           "qp_failures": int(counters.get("qp_failures", 0))}
    out.update(step_ms_median=out["step_ms"]["median"], step_ms_p99=out["step_ms"]["p99"],
               qp_ms_median=out["qp_ms"]["median"], qp_ms_p99=out["qp_ms"]["p99"])
    return out


def run_bench(quick: bool = False, backends=BACKENDS) -> dict:
    """All back-ends on ``single-lap`` (30 s with ``quick``, 110 s otherwise)."""
    duration = 30.0 if quick else None
    return {"backends": {b: bench_backend(b, "single-lap", duration) for b in backends},
            "nmpc_step_ms_median": None, "rti_vs_nmpc_cost_ratio": None,
            "note": "IPOPT NMPC baseline not implemented yet; wall times on this machine"}


def format_table(res: dict) -> str:
    """Plain-text table of :func:`run_bench` results."""
    lines = [f"{'back-end':10s} {'steps':>5s}  {'step ms med/p99/max':>22s}  "
             f"{'QP wall ms med/p99/max':>24s}  {'build ms med':>12s}  {'iter':>4s}  {'e_c RMS m':>9s}"]
    for name, r in res["backends"].items():
        s, q = r["step_ms"], r["qp_ms"]
        lines.append(f"{name:10s} {r['steps']:5d}  {s['median']:6.3f} {s['p99']:7.3f} {s['max']:7.3f}  "
                     f"{q['median']:7.3f} {q['p99']:7.3f} {q['max']:8.3f}  "
                     f"{r['build_ms']['median']:12.3f}  {r['qp_iter_median']:4.0f}  "
                     f"{r['contouring_rms_m']:9.4f}")
    lines.append(res["note"])
    return "\n".join(lines)
