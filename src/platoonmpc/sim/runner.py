"""Closed loop of one MPCC car on the plant (scenario → simulator → car → controller → QP)."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from ..mpc.controller import Context, MpccController
from ..mpc.nmpc import NmpcController
from ..road.files import load_road
from ..vehicle import PAPER_CAR
from ..vehicle.plant import DualTrackPlant, NominalPlant
from .scenario import RunConfig

SERIES = ("t", "X", "Y", "phi", "vx", "vy", "omega", "D", "delta", "v_theta", "s", "e_c", "e_l",
          "s_ref", "v_ref", "slack_max", "qp_status", "fallback", "qp_iter", "qp_ms", "build_ms",
          "step_ms", "gp_ms", "tight_lane_max_m", "tight_gap_max_m")


def make_plant(kind: str, seed: int):
    """The plant of a scenario: ``dual_track`` (the "real car") or ``nominal`` (eq. 1)."""
    return DualTrackPlant(seed=seed) if kind == "dual_track" else NominalPlant(PAPER_CAR)


def make_controller(params, cfg):
    """The controller ``cfg.kind`` selects: ``rti`` (:class:`MpccController`, QPs) or
    ``nmpc`` (:class:`~platoonmpc.mpc.nmpc.NmpcController`, NLP to convergence)."""
    return NmpcController(params, cfg) if cfg.kind == "nmpc" else MpccController(params, cfg)


def run_single(run: RunConfig, progress: bool = True, horizon_log: dict | None = None,
               controller=None) -> tuple[dict[str, np.ndarray], dict]:
    """Simulate one scenario; returns the time series (``SERIES``) and controller counters.

    The progress reference is a virtual point moving along the lane at the profile's speed
    (starting at the car); over the horizon it is extrapolated at its current speed.
    ``tight_*_max_m`` are the largest GP lane margin Δ_lat and ego rear-end margin β σ_s
    over the horizon (0 with the GP off). With the GP on and ``horizon_log`` a dict, it
    receives ``t`` (steps,), ``lane_margin_m`` and ``gap_margin_m`` (steps, N+1).
    ``controller`` replaces the one of :func:`make_controller` (e.g. an instrumented one).
    """
    sc, cfg = run.scenario, run.controller
    road = load_road(sc.road)
    ref = road.lane_reference(sc.lane)
    ctrl = controller or make_controller(PAPER_CAR, cfg)
    plant = make_plant(sc.plant, sc.seed)
    fr = ref.frame(np.array([sc.s_start]))
    v0 = sc.speed.v0
    xy0 = fr.xy[0] + sc.offset_m * fr.normal[0]
    plant.reset([xy0[0], xy0[1], fr.heading[0], v0, 0.0, 0.0])
    Ts, N = cfg.Ts, cfg.N
    steps = int(round(sc.duration_s / Ts))
    s_end = ref.length - sc.s_end_margin
    log = {k: np.full(steps, np.nan) for k in SERIES}
    s_pt, v_pt = sc.s_start, v0
    horizon = np.arange(N + 1) * Ts
    k = 0
    bar = tqdm(total=steps, desc=sc.name, unit="step", disable=not progress, leave=False)
    for k in range(steps):
        x = plant.state
        ctx = Context(reference=ref, s_ref=s_pt + v_pt * horizon)
        res = ctrl.step(x, k * Ts, ctx)
        plant.step(res.command, Ts)
        gp_on = res.lane_margin is not None
        if gp_on and horizon_log is not None:
            for key, val in (("t", k * Ts), ("lane_margin_m", res.lane_margin),
                             ("gap_margin_m", res.gap_margin)):
                horizon_log.setdefault(key, []).append(val)
        row = dict(t=k * Ts, X=x[0], Y=x[1], phi=x[2], vx=x[3], vy=x[4], omega=x[5], D=res.u[0],
                   delta=res.u[1], v_theta=res.u[2], s=res.s0, e_c=res.e_c, e_l=res.e_l,
                   s_ref=s_pt, v_ref=v_pt, slack_max=res.slack_max, qp_status=int(res.qp_status),
                   fallback={"": 0, "shifted": 1, "brake": 2}[res.fallback],
                   tight_lane_max_m=float(res.lane_margin.max()) if gp_on else 0.0,
                   tight_gap_max_m=float(res.gap_margin.max()) if gp_on else 0.0, **res.timings)
        for key in SERIES:
            log[key][k] = row[key]
        v_pt = sc.speed.speed(s_pt, v_pt, Ts)
        s_pt += v_pt * Ts
        bar.update()
        if res.s0 >= s_end:
            break
    bar.close()
    n = k + 1
    if horizon_log:
        horizon_log.update({key: np.array(val) for key, val in horizon_log.items()})
    return {key: val[:n] for key, val in log.items()}, dict(ctrl.counters)
