"""Controller benchmark: RTI per QP back-end against the full-NMPC baseline (issue #4).

Shared by ``platoonmpc bench`` and ``benchmarks/bench_controller.py``. On each scenario
(``single-lap``, ``single-braking``, dual-track plant) every QP back-end runs the same RTI
closed loop, and the IPOPT NMPC (:mod:`platoonmpc.mpc.nmpc`) runs it once more. Reported,
as median / p99 / max [ms] after the first ``WARMUP_STEPS`` steps: the whole controller
step, the back-end call (wall, including data transfer), its numerical part (DAQP:
factorisation, working-set rows, solver calls and row checks; OSQP: update + solve), the
time the solver itself reports (DAQP, OSQP; HPIPM through CasADi reports none; 0 for a
DAQP step whose unconstrained minimiser is feasible) and the QP build; for the NMPC its
step. Quality: contouring RMS [m] and :func:`closed_loop_cost` of both controllers, whose
ratio is ``rti_vs_nmpc_cost_ratio``.
"""

from __future__ import annotations

import copy

import numpy as np

from ..mpc.settings import Weights
from ..qp import make_solver
from ..road.files import load_road
from ..sim.runner import make_controller, run_single
from ..sim.scenario import load_run_config, scenario_file
from ..vehicle import PAPER_CAR

BACKENDS = ("daqp", "hpipm", "osqp")
GP_ROW = "daqp+gp"  # the default back-end with the GP model and its uncertainty layer on
SCENARIOS = ("single-lap", "single-braking")
RTI_REFERENCE = "daqp"  # the default back-end: the RTI run compared with the NMPC
WARMUP_STEPS = 5  # first steps include one-off setup (solver allocation, caches)
QUICK_DURATION_S = 3.0
QP_REPLAY_REPS = 50  # cold re-solves of each recorded QP
# the QP replay also records single-stop, whose stop and drive-off reach the input and
# friction rows (the previewed braking of single-braking no longer needs the solver)
QP_REPLAY_EXTRA = ("single-stop",)


def closed_loop_cost(log: dict, reference, weights: Weights) -> float:
    """Stage cost of eq. (12) summed over a run, on the *measured* trajectory.

    ``Σ_k q_c e_c² + q_l e_l² + q_φ e_φ² + q_ω ω² + q_S (s − s_ref)² + uᵀ R u + Δuᵀ S Δu``
    with the logged errors of the projection (``e_c``, ``e_l``, progress ``s``), ``e_φ =
    φ − Φ(s)`` wrapped to (−π, π], the applied ``u = [D, δ, v_θ]`` and ``Δu_k = u_k −
    u_{k−1}`` (0 at the first step: the input before the run is not logged). No terminal
    factor: every step of the run counts once.
    """
    w = weights
    e_phi = np.angle(np.exp(1j * (log["phi"] - reference.heading(log["s"]))))
    u = np.column_stack([log["D"], log["delta"], log["v_theta"]])
    du = np.diff(u, axis=0, prepend=u[:1])
    track = (w.q_c * log["e_c"] ** 2 + w.q_l * log["e_l"] ** 2 + w.q_phi * e_phi ** 2
             + w.q_omega * log["omega"] ** 2 + w.q_s * (log["s"] - log["s_ref"]) ** 2)
    return float(np.sum(track) + np.sum(u**2 @ np.array(w.R)) + np.sum(du**2 @ np.array(w.S)))


def _stats(v: np.ndarray) -> dict:
    v = np.asarray(v, float)
    if v.size == 0 or np.all(np.isnan(v)):
        return {"median": None, "p99": None, "max": None}
    return {"median": float(np.nanmedian(v)), "p99": float(np.nanpercentile(v, 99)),
            "max": float(np.nanmax(v))}


class _SolverClock:
    """A QP back-end that also accumulates the solve time the back-end reports, the time
    of its numerical part (``native_ms``: for DAQP the factorisation, working-set rows,
    solves and checks; NaN where not reported) and its solver calls (``rounds``)."""

    def __init__(self, solver):
        self._solver, self.condensed = solver, solver.condensed
        self.ms = self.native_ms = 0.0
        self.rounds = 0

    def solve(self, qp):
        return self._record(self._solver.solve(qp))

    def solve_condensed(self, c):
        return self._record(self._solver.solve_condensed(c))

    def _record(self, sol):
        self.ms += sol.info.get("solver_ms", np.nan)
        self.native_ms += sol.info.get("native_ms", np.nan)
        self.rounds += sol.info.get("rounds", 1)
        return sol

    def __getattr__(self, name):
        return getattr(self._solver, name)


class _Instrumented:
    """RTI controller whose back-end-reported QP time is collected per step."""

    def __init__(self, ctrl):
        self._ctrl, self.clock = ctrl, _SolverClock(ctrl.solver)
        self.solver_ms, self.native_ms, self.rounds = [], [], []
        ctrl.solver = self.clock

    def __getattr__(self, name):  # cfg, counters, xbar, ...: the controller's
        return getattr(self._ctrl, name)

    def step(self, *args):
        return self._record(self._ctrl.step(*args))

    def step_phases(self, *args):
        """The controller's phased step (what a car calls), recorded when it completes."""
        return self._record((yield from self._ctrl.step_phases(*args)))

    def _record(self, res):
        self.solver_ms.append(self.clock.ms)
        self.native_ms.append(self.clock.native_ms)
        self.rounds.append(self.clock.rounds)
        self.clock.ms = self.clock.native_ms = 0.0
        self.clock.rounds = 0
        return res


def _closed_loop(scenario: str, duration_s: float | None, changes: dict):
    run = load_run_config(scenario_file(scenario))
    run = run.replace(controller=changes)
    if duration_s is not None:
        run = run.replace(scenario={"duration_s": duration_s})
    ref = load_road(run.scenario.road).lane_reference(run.scenario.lane)
    return run, ref


def _quality(log: dict, ref, run) -> dict:
    return {"steps": int(log["t"].size),
            "contouring_rms_m": float(np.sqrt(np.mean(log["e_c"] ** 2))),
            "closed_loop_cost": closed_loop_cost(log, ref, run.controller.weights)}


def bench_backend(backend: str, scenario: str, duration_s: float | None, gp: bool = False,
                  repeat: int = 1) -> dict:
    """RTI closed loop of ``scenario`` with QP back-end ``backend`` (and the GP residual
    model with its uncertainty layer if ``gp``); timing (incl. the GP's share) and quality.

    ``repeat`` runs the loop that many times, each with a fresh controller; timings pool the
    steps of all repetitions (``step_ms_medians`` lists each one's median), quality is the
    first run's (the loop is deterministic).
    """
    changes = {"kind": "rti", "gp": {"enabled": gp},
               "qp": {"backend": backend, "max_iter": 1000 if backend == "osqp" else 200}}
    run, ref = _closed_loop(scenario, duration_s, changes)
    sl = slice(WARMUP_STEPS, None)
    keys = ("step_ms", "qp_ms", "gp_ms", "build_ms", "qp_iter")
    pooled = {k: [] for k in (*keys, "qp_solver_ms", "qp_native_ms", "rounds")}
    medians, first = [], None
    for _ in range(max(1, int(repeat))):
        ctrl = _Instrumented(make_controller(PAPER_CAR, run.controller))
        log, counters = run_single(run, progress=False, controller=ctrl)
        first = first or (log, counters)
        for k in keys:
            pooled[k].extend(log[k][sl].tolist())
        for k, v in (("qp_solver_ms", ctrl.solver_ms), ("qp_native_ms", ctrl.native_ms),
                     ("rounds", ctrl.rounds)):
            pooled[k].extend(v[WARMUP_STEPS:])
        medians.append(float(np.median(log["step_ms"][sl])))
    log, counters = first
    a = {k: np.array(v, float) for k, v in pooled.items()}
    out = {"scenario": scenario, **_quality(log, ref, run), "repeat": len(medians),
           "step_ms_medians": medians,
           "step_ms": _stats(a["step_ms"]), "qp_ms": _stats(a["qp_ms"]),
           "qp_solver_ms": _stats(a["qp_solver_ms"]), "qp_native_ms": _stats(a["qp_native_ms"]),
           "solver_calls_zero_fraction": float(np.mean(a["rounds"] == 0)),
           "qp_solver_called_ms": _stats(a["qp_solver_ms"][a["rounds"] > 0]),
           "build_ms": _stats(a["build_ms"]), "gp_ms": _stats(a["gp_ms"]),
           "qp_iter_median": float(np.median(a["qp_iter"])),
           "qp_failures": int(counters.get("qp_failures", 0)),
           "samples": {k: pooled[k] for k in ("step_ms", "qp_ms", "gp_ms", "qp_solver_ms",
                                              "qp_native_ms")}}
    return out


class _Recorder:
    """A condensed back-end that keeps a copy of every QP on which its solver was called."""

    def __init__(self, solver):
        self._solver, self.condensed, self.qps = solver, solver.condensed, []

    def solve(self, qp):
        return self._solver.solve(qp)

    def solve_condensed(self, c):
        sol = self._solver.solve_condensed(c)
        if sol.info.get("rounds", 1) > 0:
            self.qps.append(copy.deepcopy(c))
        return sol

    def __getattr__(self, name):
        return getattr(self._solver, name)


def bench_qp_replay(scenario: str, duration_s: float | None, reps: int = QP_REPLAY_REPS) -> dict:
    """The QPs of a closed loop on which DAQP had to be called, solved again ``reps`` times
    each from a cold start (no active-set warm start; the model is set up beforehand):
    the time of the numerical part (factorisation, working-set rows, DAQP, row checks) and
    DAQP's own solve time per QP, over all of them. The QP time of the paper's claim."""
    run, _ = _closed_loop(scenario, duration_s, {"kind": "rti", "qp": {"backend": RTI_REFERENCE}})
    ctrl = make_controller(PAPER_CAR, run.controller)
    ctrl.solver = recorder = _Recorder(ctrl.solver)
    run_single(run, progress=False, controller=ctrl)
    qs = run.controller.qp
    native, solver, rows, rounds = [], [], [], []
    for c in recorder.qps:
        s = make_solver(RTI_REFERENCE, c.dims, tol=qs.tol, max_iter=qs.max_iter, warm_start=False)
        s.solve_condensed(c)  # set-up (allocation) excluded
        for _ in range(reps):
            sol = s.solve_condensed(c)
            native.append(sol.info["native_ms"])
            solver.append(sol.info["solver_ms"])
        rows.append(sol.info["rows"])
        rounds.append(sol.info["rounds"])
    return {"scenario": scenario, "qps": len(recorder.qps), "reps": reps,
            "rows_median": float(np.median(rows)) if rows else None,
            "rounds_max": int(max(rounds)) if rounds else None,
            "native_ms": _stats(native), "solver_ms": _stats(solver),
            "samples": {"native_ms": native, "solver_ms": solver}}


def bench_nmpc(scenario: str, duration_s: float | None) -> dict:
    """The full-NMPC baseline on ``scenario``: step time, IPOPT iterations, quality."""
    run, ref = _closed_loop(scenario, duration_s, {"kind": "nmpc"})
    log, counters = run_single(run, progress=False)
    sl = slice(WARMUP_STEPS, None)
    return {"scenario": scenario, **_quality(log, ref, run), "step_ms": _stats(log["step_ms"][sl]),
            "nlp_iter_median": float(np.median(log["qp_iter"][sl])),
            "nlp_failures": int(counters.get("qp_failures", 0)),
            "samples": {"step_ms": log["step_ms"][sl].tolist()}}


def _pooled(runs: list[dict], key: str) -> dict:
    return _stats(np.concatenate([np.asarray(r["samples"][key], float) for r in runs]))


def run_bench(quick: bool = False, backends=BACKENDS, scenarios=SCENARIOS,
              repeat: int = 1) -> dict:
    """Every back-end and the NMPC on every scenario (``quick``: the first 3 s of each).

    Top-level per-back-end and NMPC timings pool the steps of all scenarios; the cost
    ratio is per scenario and ``worst`` (largest). ``repeat``: RTI closed loops per
    back-end and scenario (:func:`bench_backend`); the NMPC baseline runs once.
    """
    duration = QUICK_DURATION_S if quick else None
    per = {}
    for sc in scenarios:
        rti = {b: bench_backend(b, sc, duration, repeat=repeat) for b in backends}
        rti[GP_ROW] = bench_backend(RTI_REFERENCE, sc, duration, gp=True, repeat=repeat)
        nm = bench_nmpc(sc, duration)
        ref = rti.get(RTI_REFERENCE, next(iter(rti.values())))
        per[sc] = {"backends": rti, "nmpc": nm, "qp_replay": bench_qp_replay(sc, duration),
                   "rti_vs_nmpc_cost_ratio": ref["closed_loop_cost"] / nm["closed_loop_cost"],
                   "speedup_vs_nmpc": nm["step_ms"]["median"] / ref["step_ms"]["median"]}
    out_b = {}
    for b in (*backends, GP_ROW):
        runs = [per[sc]["backends"][b] for sc in scenarios]
        st, qp, solver, native, gp = (_pooled(runs, k) for k in (
            "step_ms", "qp_ms", "qp_solver_ms", "qp_native_ms", "gp_ms"))
        out_b[b] = {"step_ms": st, "qp_ms": qp, "qp_solver_ms": solver, "qp_native_ms": native,
                    "gp_ms": gp,
                    "gp_ms_median": gp["median"],
                    "step_ms_median": st["median"], "step_ms_p99": st["p99"],
                    "qp_ms_median": qp["median"], "qp_ms_p99": qp["p99"],
                    "qp_solver_ms_median": solver["median"], "qp_solver_ms_p99": solver["p99"],
                    "qp_native_ms_median": native["median"], "qp_native_ms_p99": native["p99"]}
    nm_step = _pooled([per[sc]["nmpc"] for sc in scenarios], "step_ms")
    ratios = {sc: per[sc]["rti_vs_nmpc_cost_ratio"] for sc in scenarios}
    ratios["worst"] = max(ratios.values())
    replays = [per[sc]["qp_replay"] for sc in scenarios]
    replays += [bench_qp_replay(sc, duration) for sc in QP_REPLAY_EXTRA if sc not in scenarios]
    replay = {k: _pooled(replays, k) for k in ("native_ms", "solver_ms")}
    replay["qps"] = int(sum(r["qps"] for r in replays))
    replay["scenarios"] = [r["scenario"] for r in replays]
    for r in per.values():
        for x in list(r["backends"].values()) + [r["nmpc"]]:
            x.pop("samples")
    for r in replays:
        r.pop("samples")
    span = f"first {QUICK_DURATION_S:g} s of each scenario (--quick)" if quick else "full scenarios"
    return {"backends": out_b, "nmpc_step": nm_step, "nmpc_step_ms_median": nm_step["median"],
            "qp_replay": replay, "qp_replay_solver_ms_median": replay["solver_ms"]["median"],
            "qp_replay_solver_ms_p99": replay["solver_ms"]["p99"],
            "qp_replay_native_ms_median": replay["native_ms"]["median"],
            "qp_replay_native_ms_p99": replay["native_ms"]["p99"],
            "rti_vs_nmpc_cost_ratio": ratios,
            "speedup_vs_nmpc": min(r["speedup_vs_nmpc"] for r in per.values()),
            "scenarios": per,
            "repeat": int(repeat),
            "note": f"{span}; RTI = {RTI_REFERENCE}; wall times on this machine, first "
                    f"{WARMUP_STEPS} steps dropped; RTI loops run {int(repeat)}x"}


def _ms(d: dict) -> str:
    return " ".join("   n/a" if d[k] is None else f"{d[k]:6.3f}" for k in ("median", "p99", "max"))


def format_table(res: dict) -> str:
    """Plain-text tables of :func:`run_bench` results."""
    lines = []
    for sc, r in res["scenarios"].items():
        lines.append(f"{sc + ':':15s} steps  {'step ms med/p99/max':>20s}  {'QP wall ms':>20s}  "
                     f"{'QP numerical part':>20s}  {'QP solver-reported':>20s}  iter  e_c RMS m  "
                     "closed-loop cost")
        for name, b in r["backends"].items():
            lines.append(f"  {name:13s} {b['steps']:5d}  {_ms(b['step_ms'])}  {_ms(b['qp_ms'])}  "
                         f"{_ms(b['qp_native_ms'])}  {_ms(b['qp_solver_ms'])}  "
                         f"{b['qp_iter_median']:4.0f}  "
                         f"{b['contouring_rms_m']:9.4f}  {b['closed_loop_cost']:.6g}")
        n = r["nmpc"]
        lines.append(f"  {'nmpc (ipopt)':13s} {n['steps']:5d}  {_ms(n['step_ms'])}  {'':20s}  "
                     f"{'':20s}  {'':20s}  {n['nlp_iter_median']:4.0f}  "
                     f"{n['contouring_rms_m']:9.4f}  "
                     f"{n['closed_loop_cost']:.6g}")
        lines.append(f"  RTI/NMPC cost ratio {r['rti_vs_nmpc_cost_ratio']:.4f}, NMPC/RTI step "
                     f"time {r['speedup_vs_nmpc']:.1f}x")
        reps = {name: b["step_ms_medians"] for name, b in r["backends"].items()
                if len(b.get("step_ms_medians", [])) > 1}
        if reps:
            lines.append("  step median per run: " + "; ".join(
                f"{name} " + " ".join(f"{m:.3f}" for m in v) for name, v in reps.items()))
        q = r["qp_replay"]
        lines.append(f"  QP replay ({RTI_REFERENCE}, {q['qps']} QPs with a solver call, {q['reps']} "
                     f"cold solves each, median {q['rows_median']} working rows): numerical part "
                     f"ms {_ms(q['native_ms'])}, solver-reported {_ms(q['solver_ms'])}")
        if RTI_REFERENCE in r["backends"]:
            zero = r["backends"][RTI_REFERENCE]["solver_calls_zero_fraction"]
            called = r["backends"][RTI_REFERENCE]["qp_solver_called_ms"]
            lines.append(f"  {RTI_REFERENCE}: {100 * zero:.0f} % of steps needed no solver call "
                         "(the unconstrained minimiser violated no row); solver-reported ms "
                         f"med/p99/max over the steps with a call: {_ms(called)}")
    q = res["qp_replay"]
    lines.append(f"QP replay pooled over {', '.join(q['scenarios'])} ({q['qps']} QPs with a "
                 f"solver call): numerical part ms {_ms(q['native_ms'])}, solver-reported "
                 f"{_ms(q['solver_ms'])}")
    lines.append(f"worst cost ratio {res['rti_vs_nmpc_cost_ratio']['worst']:.4f}; smallest "
                 f"speed-up {res['speedup_vs_nmpc']:.1f}x; NMPC step median "
                 f"{res['nmpc_step_ms_median']:.2f} ms")
    g = res["backends"][GP_ROW]
    lines.append(f"GP on ({GP_ROW}): step median {g['step_ms']['median']:.3f} ms, p99 "
                 f"{g['step_ms']['p99']:.3f} ms; GP share (mean, Jacobian, variance, eq. (8), "
                 f"margins) median {g['gp_ms']['median']:.3f} ms")
    lines.append(res["note"])
    return "\n".join(lines)
