"""Run metrics: tracking, lane and friction violations, solver health and timing."""

from __future__ import annotations

import numpy as np

from ..vehicle.params import G, VehicleParams


def body_corners(X, Y, phi, length: float, width: float) -> np.ndarray:
    """Corner points of the car body [m], shape (n, 4, 2) (CoG at the body centre)."""
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
    dl = np.array([1, 1, -1, -1]) * length / 2
    dw = np.array([1, -1, 1, -1]) * width / 2
    return np.stack([X[:, None] + c * dl - s * dw, Y[:, None] + s * dl + c * dw], axis=-1)


def lane_violations(log: dict, reference, params: VehicleParams) -> int:
    """Steps with any body corner outside the lane corridor of ``reference``."""
    P = body_corners(log["X"], log["Y"], log["phi"], params.length_m, params.width_m)
    n = P.shape[0]
    s_guess = np.repeat(log["s"], 4)
    fr = reference.project(P.reshape(-1, 2), s_guess=s_guess)
    left, right = reference.widths(fr.s)
    out = (fr.e_c > left + 1e-9) | (-fr.e_c > right + 1e-9)
    return int(out.reshape(n, 4).any(axis=1).sum())


def friction_violations(log: dict, mu: float, dt: float) -> int:
    """Steps where the planar acceleration of the CoG exceeds μ g (finite differences)."""
    vx, vy, om = log["vx"], log["vy"], log["omega"]
    if vx.size < 2:
        return 0
    ax = np.diff(vx) / dt - vy[:-1] * om[:-1]
    ay = np.diff(vy) / dt + vx[:-1] * om[:-1]
    return int((np.hypot(ax, ay) > mu * G).sum())


def compute_metrics(log: dict, counters: dict, reference, params: VehicleParams, mu: float,
                    dt: float, gp_enabled: bool = False) -> dict:
    """The ``metrics.json`` of a run (see the README of ``platoonmpc run`` and docs/gp.md).

    ``tightening_lane_max_m`` / ``tightening_gap_max_m``: largest GP lane margin Δ_lat and
    ego rear-end margin β σ_s,ego over the run and horizon [m]; ``gp_ms_*`` the layer's
    time per step (eqs. 6–8, 13).
    """
    ec, step, qp = log["e_c"], log["step_ms"], log["qp_ms"]
    return {
        "steps": int(ec.size),
        "contouring_rms_m": float(np.sqrt(np.mean(ec**2))),
        "contouring_max_m": float(np.max(np.abs(ec))),
        "lane_violations": lane_violations(log, reference, params),
        "friction_violations": friction_violations(log, mu, dt),
        "speed_rms_error_mps": float(np.sqrt(np.mean((log["vx"] - log["v_ref"]) ** 2))),
        "qp_failures": int(counters.get("qp_failures", 0)),
        "fallback_shifted": int(counters.get("fallback_shifted", 0)),
        "fallback_brake": int(counters.get("fallback_brake", 0)),
        "slack_max": float(np.max(log["slack_max"])),
        "slack_events": int(counters.get("slack_events", 0)),
        "step_ms_median": float(np.median(step)),
        "step_ms_p99": float(np.percentile(step, 99)),
        "qp_ms_median": float(np.median(qp)),
        "qp_ms_p99": float(np.percentile(qp, 99)),
        **_solver_times(log),
        "qp_iter_median": float(np.median(log["qp_iter"])),
        "qp_iter_max": int(np.max(log["qp_iter"])),
        "distance_m": float(log["s"][-1] - log["s"][0]),
        "gp_enabled": bool(gp_enabled),
        "tightening_lane_max_m": float(np.max(log["tight_lane_max_m"])),
        "tightening_gap_max_m": float(np.max(log["tight_gap_max_m"])),
        "gp_ms_median": float(np.median(log["gp_ms"])),
        "gp_ms_p99": float(np.percentile(log["gp_ms"], 99)),
    }


def _solver_times(log: dict) -> dict:
    """Median and p99 of the QP solver's own reported time [ms] (``qp_solver_ms``; None
    when the back-end reports none, or for the NLP)."""
    x = np.asarray(log.get("qp_solver_ms", ()), float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"qp_solver_ms_median": None, "qp_solver_ms_p99": None}
    return {"qp_solver_ms_median": float(np.median(x)),
            "qp_solver_ms_p99": float(np.percentile(x, 99))}
