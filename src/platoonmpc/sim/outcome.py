"""A run's ``metrics.json``: each car's tracking and solver health, and the platoon's safety.

One car: the single-car metrics of :func:`platoonmpc.sim.metrics.compute_metrics`. A
platoon: the keys of :func:`platoonmpc.sim.platoon_metrics.platoon_metrics` (collisions,
gaps, spacing errors, string stability, TTC), the worst car's tracking and the sum of
its events, all cars' controller step times pooled, the loop's real-time factor, and
``per_car``: each car's single-car metrics.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from .metrics import body_corners, compute_metrics
from .platoon_metrics import collision_events, platoon_metrics
from .scenario import RunConfig
from .simulator import SimResult

__all__ = ["run_metrics", "cars_in_lane", "nan_commands", "regime_metrics", "speed_overshoot"]


def cars_in_lane(logs: list[dict], bodies, lane_reference) -> int:
    """Cars whose whole body is inside ``lane_reference``'s corridor at the last step."""
    count = 0
    for log, (length, width) in zip(logs, bodies):
        P = body_corners(log["X"][-1:], log["Y"][-1:], log["phi"][-1:], length, width)[0]
        fr = lane_reference.project(P, s_guess=np.full(4, log["s"][-1]))
        left, right = lane_reference.widths(fr.s)
        count += bool(np.all((fr.e_c <= left) & (-fr.e_c <= right)))
    return count


def nan_commands(logs: list[dict]) -> int:
    """Steps × cars whose applied command (``D`` or ``delta``) is not finite."""
    return int(sum(np.count_nonzero(~(np.isfinite(lg["D"]) & np.isfinite(lg["delta"])))
                   for lg in logs))


def run_metrics(result: SimResult, run: RunConfig) -> dict:
    """The metrics of a finished run (keys documented in the README, ``platoonmpc run``)."""
    sc, cfg = run.scenario, run.controller
    gp_on = cfg.gp.enabled
    per_car = [compute_metrics(log, cnt, result.reference, car.params, cfg.limits.mu, cfg.Ts,
                               gp_enabled=gp_on)
               for log, cnt, car in zip(result.logs, result.counters, result.cars)]
    rtf = result.sim_s / result.wall_s if result.wall_s > 0 else None
    est = estimation_errors(result.logs) if sc.sensing is not None else None
    if sc.platoon is None:
        return dict(per_car[0], cars=1, realtime_factor=rtf, estimation_error=est,
                    nan_commands=nan_commands(result.logs))
    bodies = [(c.params.length_m, c.params.width_m) for c in result.cars]
    out = platoon_metrics(result.logs, bodies, sc.platoon.d0_m, cfg.limits.d_safe_m, cfg.Ts)
    steps = np.concatenate([lg["step_ms"] for lg in result.logs])
    out.update(
        contouring_max_m=max(m["contouring_max_m"] for m in per_car),
        contouring_rms_m=max(m["contouring_rms_m"] for m in per_car),
        lane_violations=sum(m["lane_violations"] for m in per_car),
        friction_violations=sum(m["friction_violations"] for m in per_car),
        nan_commands=nan_commands(result.logs),
        qp_failures=sum(m["qp_failures"] for m in per_car),
        fallback_shifted=sum(m["fallback_shifted"] for m in per_car),
        fallback_brake=sum(m["fallback_brake"] for m in per_car),
        slack_max=max(m["slack_max"] for m in per_car),
        tightening_lane_max_m=max(m["tightening_lane_max_m"] for m in per_car),
        tightening_gap_max_m=max(m["tightening_gap_max_m"] for m in per_car),
        step_ms_median=float(np.median(steps)), step_ms_p99=float(np.percentile(steps, 99)),
        realtime_factor=rtf, steps=int(result.logs[0]["t"].size), gp_enabled=bool(gp_on),
        messages_received=sum(c["messages_received"] for c in result.counters),
        messages_rejected=sum(c["messages_rejected"] for c in result.counters),
        topology=sc.platoon.graph.topology, d0_m=sc.platoon.d0_m,
        cars_in_target_lane=None,
        collision_events=[dict(e, cars=list(e["cars"])) for e in collision_events(result.logs, bodies)],
        per_car=per_car)
    out["estimation_error"] = est
    out.update(regime_metrics(result.logs, result.transitions, cfg.Ts))
    out["speed_overshoot_mps"] = speed_overshoot(result.logs)
    out["plausibility_rejections"] = dict(sum((c.checker.rejected for c in result.cars),
                                              Counter()))
    out["v2v"] = result.channel_stats.get("total", {})
    if sc.lane_change is not None:
        from ..road.files import load_road

        target = load_road(sc.road).lane_reference(sc.lane_change.lane_to)
        out["cars_in_target_lane"] = cars_in_lane(result.logs, bodies, target)
        out["lane_change_start_m"] = result.lane_change_s
    return out


def regime_metrics(logs: list[dict], transitions: list[dict], dt: float) -> dict:
    """GDU metrics: time in each regime per car, the transitions, the regimes visited
    (consecutive repeats collapsed), the final regime, per car."""
    from ..supervisor.regime import REGIME_NAMES

    names = [REGIME_NAMES[r] for r in sorted(REGIME_NAMES)]
    time_s, visited, final = [], [], []
    for log in logs:
        reg = log["regime"].astype(int)
        time_s.append({n: float(dt * np.count_nonzero(reg == r)) for r, n in enumerate(names)})
        seq = [names[reg[0]]] + [names[b] for a, b in zip(reg[:-1], reg[1:]) if a != b]
        visited.append(seq)
        final.append(names[reg[-1]])
    return {"regime_time_s": time_s, "transitions": transitions, "regimes_visited": visited,
            "final_regime": final}


def speed_overshoot(logs: list[dict]) -> list[float]:
    """Per follower: max |v_x − v_x,leader| [m/s] once the leader's reference speed has
    settled (after the last step at which its ``v_ref`` changes).

    The paper's ACC claim (Fig. 5): the transient "becomes more conservative and a larger
    overshoot appears toward the rear of the platoon".
    """
    v_ref = logs[0]["v_ref"]
    moving = np.flatnonzero(np.abs(np.diff(v_ref)) > 1e-9)
    start = int(moving[-1]) + 1 if moving.size else 0
    lead = logs[0]["vx"][start:]
    return [float(np.max(np.abs(lg["vx"][start:] - lead))) for lg in logs[1:]]


def estimation_errors(logs: list[dict]) -> dict:
    """RMS and max over all cars of the state estimate's error (x̂ − x, true state):
    planar position [m], heading [rad], longitudinal speed [m/s]."""
    out = {}
    for key in ("est_err_pos_m", "est_err_psi_rad", "est_err_vx_mps"):
        e = np.concatenate([lg[key] for lg in logs])
        out[key.removeprefix("est_err_") + "_rms"] = float(np.sqrt(np.mean(e ** 2)))
        out[key.removeprefix("est_err_") + "_max"] = float(np.max(np.abs(e)))
    return out
