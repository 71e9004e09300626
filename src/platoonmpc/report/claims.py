"""The paper's claims about its Figs. 2–5, each a criterion measured on a run's logs.

Every criterion is a function of the logs (one dict of arrays per car, leader first, the
series of :data:`platoonmpc.sim.simulator.SERIES`: ``t`` [s], ``s`` [m], ``vx``, ``vy``,
``v_ref`` [m/s], ``step_ms``, ``qp_ms`` [ms], ...) and of stated thresholds, and returns
a :class:`Claim`: the paper's words, the figure measured, the criterion and whether it
holds. Thresholds are module constants, chosen from the claim's wording (not from our
results); each criterion fails on a run that lacks the property (``tests/report``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Sequence

import numpy as np

from ..sim.outcome import speed_overshoot
from ..sim.platoon_metrics import count_collisions, spacing_errors

__all__ = ["Claim", "spacing_oscillation_decays", "string_stable", "lane_change_onset",
           "lateral_transient_bounded", "lateral_transient_decays",
           "gaps_above_safety_while_braking", "collision_free", "overshoot_grows_to_rear",
           "step_within_period", "qp_time_paper", "acc_more_conservative", "PAPER"]

DECAY_FACTOR = 0.25
"""'Decays': the late envelope is at most this fraction of the peak after the excitation."""
LATE_FRACTION = 1 / 3
"""Fig. 2: the late window is the run's last third."""
LANE_CHANGE_T_S = 37.0
"""Fig. 3: 'The lane change starts at about 37 s'."""
ONSET_TOL_S = 2.0
"""Fig. 3: 'about' 37 s: the onset within ± this [s]."""
ONSET_LEVEL = 0.1
"""Fig. 3: onset when |Δv_y| first reaches this fraction of its peak."""
LATE_WINDOW_S = 5.0
"""Fig. 3: 'decays after the manoeuvre' is judged over the run's last 5 s, which must
start at least this long after the last car's peak."""
SPEED_TOL_MPS = 1.0
PREVIEW_S = 2.0  # the leader's speed before a reference change is its fastest over this [s]
"""Fig. 4: the braking is 30 → 6 m/s within this tolerance (before / at the end)."""
PAPER_QP_MEAN_MS = 0.04
PAPER_QP_CRITICAL_MS = 0.08
WARMUP_STEPS = 5
"""First steps of each car left out of timing statistics (one-off allocations)."""
MIN_EXCITATION_M = 1e-3
"""Fig. 2: a peak spacing error below this [m] is no oscillation at all."""
MIN_TRANSIENT_MPS = 1e-4
"""Fig. 3: a peak |Δv_y| below this [m/s] is no lane change at all."""

PAPER = {
    "fig2": "all vehicles track the common road geometry while preserving the desired "
            "inter-vehicle spacing [...] as shown in Fig. 2, where the leader changes its "
            "velocity, causing an oscillation of the follower vehicles. (Fig. 2: The "
            "oscillation is caused by leader-speed change from 22 to 15 m/s.)",
    "fig3-onset": "The lane change starts at about 37s, while the oscillations observed "
                  "beforehand are due to the road geometry.",
    "fig3-transient": "The transient caused by the reference update remains bounded and "
                      "decays after the manoeuvre, confirming stable tracking.",
    "fig4": "the leader decelerates from 30 m/s to 6 m/s while the platoon travels through "
            "a curved road segment. [...] the inter-vehicle distances remain above the "
            "safety threshold.",
    "fig5-collisions": "The string remains collision-free",
    "fig5-overshoot": "the transient becomes more conservative and a larger overshoot "
                      "appears toward the rear of the platoon.",
    "acc-vs-plf": "the cooperative preview available in platooning mode is replaced by a "
                  "more conservative state-estimation mechanism [...] the unsafe case "
                  "confirms safe fallback operation at the price of reduced performance.",
    "realtime": "the controller operates with T_s,MPC = 0.10 s, prediction horizon N_p = 20, "
                "and one sparse QP solve per control update. [...] the use of a sparse SQP "
                "formulation ensures real-time feasibility",
    "qp-time": "each sparse QP required about 0.04 ms on average and less than 0.08 ms in "
               "the most critical cases.",
}


@dataclass(frozen=True)
class Claim:
    """One claim checked on one run (a row of ``claims.json``).

    Attributes
    ----------
    id, figure : str
        Identifier (``fig2-spacing-decays``) and the paper's figure or section.
    claim : str
        What is measured and how, in our words.
    paper : str
        The paper's words.
    measured : float, list of float or None
        The figure measured (None: nothing to measure, the claim fails).
    unit : str
        Unit of ``measured``.
    threshold : str
        The criterion ``measured`` is held to (``"≤ 0.25"``).
    passed : bool
    run : str
        The run(s) it was measured on.
    detail : dict
        Secondary figures (peak, windows, preconditions).
    """

    id: str
    figure: str
    claim: str
    paper: str
    measured: float | list | None
    unit: str
    threshold: str
    passed: bool
    run: str = ""
    detail: dict = field(default_factory=dict)

    def on(self, run: str, suffix: str = "") -> "Claim":
        """The claim labelled with the run it was measured on (and an id suffix)."""
        return replace(self, run=run, id=self.id + suffix)

    def as_dict(self) -> dict:
        out = asdict(self)
        out["passed"] = bool(out["passed"])
        return out


def _f(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def _gaps(logs: Sequence[dict]) -> np.ndarray:
    """CoG gaps s_{i−1} − s_i [m], one row per follower."""
    s = np.stack([np.asarray(g["s"], float) for g in logs])
    return s[:-1] - s[1:]


def _reference_change(logs: Sequence[dict]) -> float | None:
    """First time [s] the leader's reference speed leaves its initial value."""
    t, v = np.asarray(logs[0]["t"], float), np.asarray(logs[0]["v_ref"], float)
    k = np.flatnonzero(np.abs(v - v[0]) > 1e-9)
    return float(t[k[0]]) if k.size else None


# ---------------------------------------------------------------------- Fig. 2
def spacing_oscillation_decays(logs: Sequence[dict], d0: float,
                               baseline: Sequence[dict] | None = None,
                               factor: float = DECAY_FACTOR) -> Claim:
    """Fig. 2: the followers' spacing-error envelope ``max_i |e_i|`` over the run's last
    third is at most ``factor`` × its peak between the leader's speed change (the first
    change of its ``v_ref``) and that last third (a growing oscillation gives a ratio
    above 1). ``e_i = s_{i−1} − s_i − d0``; with ``baseline`` (the run's undisturbed twin,
    :func:`platoonmpc.sim.string_stability.undisturbed`) less the twin's ``e_i``, which
    removes what the road and the cars' sensor noise do to the gaps anyway."""
    t = np.asarray(logs[0]["t"], float)
    what = ("e_i − e_i(twin without the change, same seeds)" if baseline is not None
            else "e_i = s_(i−1) − s_i − d0")
    base = dict(id="fig2-spacing-decays", figure="Fig. 2", paper=PAPER["fig2"], unit="-",
                threshold=f"≤ {factor:g}",
                claim=f"the spacing oscillation the leader's speed change causes decays: "
                      f"max |e| over the run's last third ≤ {factor:g} × its peak from "
                      f"the change to there ({what})")
    t_step = _reference_change(logs) if len(logs) > 1 else None
    if t_step is None:
        return Claim(**base, measured=None, passed=False,
                     detail={"why": "no follower, or the leader's speed never changes"})
    e = spacing_errors(logs, d0)
    if baseline is not None:
        e = e - spacing_errors(baseline, d0)
    e = np.abs(e)
    late = t >= t[0] + (1 - LATE_FRACTION) * (t[-1] - t[0]) - 1e-9
    after = (t >= t_step) & ~late
    peak = float(np.max(e[:, after])) if after.any() else 0.0
    detail = {"t_change_s": t_step, "peak_m": peak, "late_from_s": float(t[late][0]),
              "late_max_m": float(np.max(e[:, late])), "factor": factor}
    if t[late][0] <= t_step:
        return Claim(**base, measured=None, passed=False,
                     detail=dict(detail, why="the last third starts before the change"))
    if peak < MIN_EXCITATION_M:
        return Claim(**base, measured=None, passed=False,
                     detail=dict(detail, why="no oscillation after the change"))
    ratio = detail["late_max_m"] / peak
    return Claim(**base, measured=ratio, passed=ratio <= factor, detail=detail)


def string_stable(logs: Sequence[dict], baseline: Sequence[dict], d0: float) -> Claim:
    """Fig. 2, by number (the platoon issue's criterion): the oscillation decays *along
    the string*, ``max_i ‖e_i‖₂ / ‖e_{i−1}‖₂ ≤ 1`` over the followers, on the errors less
    those of the undisturbed twin (:mod:`platoonmpc.sim.string_stability`: with each car's
    sensor noise a floor in every gap, the plain ratio would count how the floors add up)."""
    from ..sim.string_stability import manoeuvre_response

    base = dict(id="fig2-string-stable", figure="Fig. 2", paper=PAPER["fig2"], unit="-",
                threshold="≤ 1",
                claim="the leader's speed change decays along the string: the largest "
                      "‖e_i − e_i(twin)‖₂ / ‖e_(i−1) − e_(i−1)(twin)‖₂ over the followers "
                      "(twin: the same run and seeds without the change)")
    if len(logs) < 3:
        return Claim(**base, measured=None, passed=False,
                     detail={"why": "fewer than two followers"})
    r = manoeuvre_response(logs, baseline, d0)
    ratio = r["string_stability_ratio_manoeuvre"]
    detail = {k: r[k] for k in ("string_stability_ratio", "manoeuvre_error_rms_m",
                                "twin_spacing_error_rms_m", "spacing_error_rms_m")}
    return Claim(**base, measured=ratio, passed=ratio is not None and ratio <= 1.0,
                 detail=detail)


# ---------------------------------------------------------------------- Fig. 3
def _lateral_transient(logs, baseline) -> tuple[np.ndarray, np.ndarray]:
    """t and |Δv_y| (cars × steps): lateral velocity minus that of the same run without
    the lane change (what the reference update causes, the road geometry removed)."""
    if len(logs) != len(baseline):
        raise ValueError(f"baseline has {len(baseline)} cars, the run {len(logs)}")
    t, tb = np.asarray(logs[0]["t"], float), np.asarray(baseline[0]["t"], float)
    if t.shape != tb.shape or not np.allclose(t, tb):
        raise ValueError("the baseline run's time steps differ from the run's")
    dv = np.stack([np.asarray(a["vy"], float) - np.asarray(b["vy"], float)
                   for a, b in zip(logs, baseline)])
    return t, np.abs(dv)


def lane_change_onset(logs, baseline, expected_s: float = LANE_CHANGE_T_S,
                      tol_s: float = ONSET_TOL_S, level: float = ONSET_LEVEL) -> Claim:
    """Fig. 3: the lane change starts at ≈ 37 s: the first time any car's |Δv_y| (against
    the run without the lane change) reaches ``level`` × its peak is within
    ``expected_s ± tol_s``."""
    t, dv = _lateral_transient(logs, baseline)
    base = dict(id="fig3-lane-change-onset", figure="Fig. 3", paper=PAPER["fig3-onset"],
                unit="s", threshold=f"{expected_s:g} ± {tol_s:g} s",
                claim=f"onset of the lane change's lateral-velocity transient: first time "
                      f"|Δv_y| ≥ {level:g} × its peak (Δv_y: against the same run without "
                      f"the lane change, which removes the road geometry's share)")
    peak = float(dv.max())
    if peak < MIN_TRANSIENT_MPS:
        return Claim(**base, measured=None, passed=False,
                     detail={"peak_mps": peak, "why": "no lateral transient: no lane change"})
    onset = float(t[np.argmax(np.any(dv >= level * peak, axis=0))])
    return Claim(**base, measured=onset, passed=abs(onset - expected_s) <= tol_s,
                 detail={"peak_mps": peak})


def lateral_transient_bounded(logs, baseline) -> Claim:
    """Fig. 3: the lane change's transient is bounded: peak |Δv_y| over cars and steps is
    no larger than the lateral velocity the road geometry alone causes in the run without
    the lane change, up to the time the lane change starts (max |v_y| there; the paper sets
    the two side by side)."""
    t, dv = _lateral_transient(logs, baseline)
    peak = float(dv.max())
    k0 = int(np.argmax(np.any(dv >= ONSET_LEVEL * peak, axis=0))) if peak > 0 else t.size
    road = float(max(np.max(np.abs(np.asarray(b["vy"], float)[:max(k0, 1)]))
                     for b in baseline))
    ok = peak >= MIN_TRANSIENT_MPS and peak <= road
    return Claim(id="fig3-transient-bounded", figure="Fig. 3", paper=PAPER["fig3-transient"],
                 claim="the lane change's lateral-velocity transient stays bounded: peak "
                       "|Δv_y| ≤ the peak |v_y| the road geometry causes before it",
                 measured=peak, unit="m/s", threshold=f"≤ {road:.4f} m/s (road geometry)",
                 passed=bool(ok), detail={"road_geometry_peak_mps": road,
                                          "onset_s": float(t[min(k0, t.size - 1)])})


def lateral_transient_decays(logs, baseline, factor: float = DECAY_FACTOR,
                             late_s: float = LATE_WINDOW_S) -> Claim:
    """Fig. 3: the transient decays after the manoeuvre: max |Δv_y| over the run's last
    ``late_s`` seconds ≤ ``factor`` × its peak before them; the window must start
    ``late_s`` or more after the last car's onset (else the run is too short to tell)."""
    t, dv = _lateral_transient(logs, baseline)
    base = dict(id="fig3-transient-decays", figure="Fig. 3", paper=PAPER["fig3-transient"],
                unit="-", threshold=f"≤ {factor:g}",
                claim=f"the transient decays after the manoeuvre: max |Δv_y| over the last "
                      f"{late_s:g} s ≤ {factor:g} × its peak before them")
    late = t >= t[-1] - late_s + 1e-9
    peak = float(dv[:, ~late].max()) if (~late).any() else 0.0
    detail = {"peak_mps": peak, "late_max_mps": float(dv[:, late].max()), "factor": factor,
              "late_from_s": float(t[late][0])}
    overall = float(dv.max())
    if overall < MIN_TRANSIENT_MPS:
        return Claim(**base, measured=None, passed=False,
                     detail=dict(detail, why="no lateral transient: no lane change"))
    # every car's own transient must have begun late_s or more before the window
    last_onset = float(max(t[np.argmax(row >= ONSET_LEVEL * overall)] for row in dv))
    detail["last_car_onset_s"] = last_onset
    if t[late][0] < last_onset + late_s:
        return Claim(**base, measured=None, passed=False,
                     detail=dict(detail, why="the run ends too soon after the transient"))
    ratio = detail["late_max_mps"] / peak
    return Claim(**base, measured=ratio, passed=ratio <= factor, detail=detail)


# ---------------------------------------------------------------------- Fig. 4
def gaps_above_safety_while_braking(logs, d_safe: float, v_from: float = 30.0,
                                    v_to: float = 6.0, curvature=None) -> Claim:
    """Fig. 4: every CoG gap ``s_{i−1} − s_i`` stays ≥ ``d_safe`` from the leader's braking
    onset (first change of its ``v_ref``) to the end, and the run is that braking: the
    leader at ``v_from`` (± :data:`SPEED_TOL_MPS`) in the :data:`PREVIEW_S` before it (its
    fastest speed there: a leader that previews its profile starts braking a little before
    its reference point does) and at ``v_to`` (±) at the end. ``curvature``: the leader's
    path curvature per step [1/m], reported only."""
    base = dict(id="fig4-gaps-above-safety", figure="Fig. 4", paper=PAPER["fig4"], unit="m",
                threshold=f"≥ d_safe = {d_safe:g} m",
                claim=f"smallest CoG gap from the braking onset to the end ≥ d_safe, in a "
                      f"{v_from:g} → {v_to:g} m/s braking of the leader")
    t_b = _reference_change(logs) if len(logs) > 1 else None
    if t_b is None:
        return Claim(**base, measured=None, passed=False,
                     detail={"why": "no follower, or the leader never brakes"})
    t, vx = np.asarray(logs[0]["t"], float), np.asarray(logs[0]["vx"], float)
    win = t >= t_b
    k0 = int(np.argmax(win))
    gap = _gaps(logs)[:, win]
    f, k = np.unravel_index(np.argmin(gap), gap.shape)
    before = (t >= t_b - PREVIEW_S - 1e-9) & (t <= t_b + 1e-9)
    v_before = float(vx[before].max())
    detail = {"braking_onset_s": t_b, "leader_vx_at_onset_mps": float(vx[k0]),
              "leader_vx_before_onset_max_mps": v_before,
              "leader_vx_end_mps": float(vx[-1]), "leader_vx_min_mps": float(vx[win].min()),
              "min_gap_follower": int(f + 1), "min_gap_t_s": float(t[win][k])}
    if curvature is not None:
        kappa = np.abs(np.asarray(curvature, float)[win])
        detail["min_radius_m"] = _f(1 / kappa.max()) if kappa.max() > 0 else None
    braking = (abs(v_before - v_from) <= SPEED_TOL_MPS and abs(vx[-1] - v_to) <= SPEED_TOL_MPS)
    min_gap = float(gap[f, k])
    if not braking:
        detail["why"] = f"the leader does not brake {v_from:g} → {v_to:g} m/s"
    return Claim(**base, measured=min_gap, passed=bool(braking and min_gap >= d_safe),
                 detail=detail)


# ---------------------------------------------------------------------- Fig. 5
def collision_free(logs, bodies) -> Claim:
    """Fig. 5: no two car bodies ever overlap
    (:func:`platoonmpc.sim.platoon_metrics.count_collisions`)."""
    n = count_collisions(logs, bodies)
    return Claim(id="fig5-collision-free", figure="Fig. 5", paper=PAPER["fig5-collisions"],
                 claim="no two car bodies overlap at any step (every pair checked)",
                 measured=float(n), unit="colliding pairs", threshold="= 0", passed=n == 0)


def overshoot_grows_to_rear(logs) -> Claim:
    """Fig. 5: each follower's speed overshoot (max |v_x − v_x,leader| once the leader's
    reference has settled, :func:`platoonmpc.sim.outcome.speed_overshoot`) is at least its
    predecessor's, and the last follower's exceeds the first's."""
    base = dict(id="fig5-overshoot-grows-to-rear", figure="Fig. 5",
                paper=PAPER["fig5-overshoot"], unit="m/s",
                threshold="non-decreasing from car 1 to the last, last > first",
                claim="speed overshoot per follower (max |v_x − v_x,leader| after the "
                      "leader's reference settles) grows toward the rear")
    if len(logs) < 3:
        return Claim(**base, measured=None, passed=False,
                     detail={"why": "needs two followers or more"})
    ov = speed_overshoot(list(logs))
    ok = all(b >= a for a, b in zip(ov[:-1], ov[1:])) and ov[-1] > ov[0]
    return Claim(**base, measured=[float(v) for v in ov], passed=bool(ok))


def acc_more_conservative(acc_logs, plf_logs) -> Claim:
    """Fig. 5 against Fig. 2 (same leader profile): every follower's speed overshoot is
    larger under ACC (radar + KF) than under PLF (V2V preview); measured: the smallest
    difference ACC − PLF over followers [m/s], which must be > 0."""
    base = dict(id="acc-vs-plf-overshoot", figure="Fig. 5 vs Fig. 2",
                paper=PAPER["acc-vs-plf"], unit="m/s", threshold="> 0 for every follower",
                claim="speed overshoot of every follower larger under ACC than under PLF "
                      "for the same 22 → 15 m/s leader: min over followers of ACC − PLF")
    if len(acc_logs) != len(plf_logs) or len(acc_logs) < 2:
        return Claim(**base, measured=None, passed=False,
                     detail={"why": "the runs need the same number of cars (≥ 2)"})
    acc, plf = speed_overshoot(list(acc_logs)), speed_overshoot(list(plf_logs))
    diff = min(a - p for a, p in zip(acc, plf))
    return Claim(**base, measured=float(diff), passed=diff > 0,
                 detail={"acc_mps": acc, "plf_mps": plf})


# ---------------------------------------------------------------------- timing
def pooled(runs: Sequence[Sequence[dict]], key: str) -> np.ndarray:
    """Finite values of series ``key`` of every car of every run, without each car's first
    :data:`WARMUP_STEPS` steps (none from a log without the series: a run folder written
    before it existed)."""
    parts = [np.asarray(g[key], float)[WARMUP_STEPS:] for logs in runs for g in logs
             if key in g]
    v = np.concatenate(parts) if parts else np.empty(0)
    return v[np.isfinite(v)]


def step_within_period(runs: Sequence[Sequence[dict]], Ts: float) -> Claim:
    """Real time: the p99 of the whole controller step (QP build, solve, GP; all cars of
    ``runs`` pooled) is below the control period ``Ts`` [s]."""
    v = pooled(runs, "step_ms")
    base = dict(id="realtime-step", figure="Sec. IV", paper=PAPER["realtime"], unit="ms",
                threshold=f"< T_s = {1e3 * Ts:g} ms",
                claim="p99 of the whole controller step (linearisation, QP, GP), every car "
                      "of the Figs. 2–5 runs pooled, below the control period")
    if v.size == 0:
        return Claim(**base, measured=None, passed=False, detail={"why": "no steps"})
    p99 = float(np.percentile(v, 99))
    return Claim(**base, measured=p99, passed=p99 < 1e3 * Ts,
                 detail={"median_ms": float(np.median(v)), "max_ms": float(v.max()),
                         "steps": int(v.size)})


def qp_time_paper(runs: Sequence[Sequence[dict]]) -> list[Claim]:
    """The paper's QP times: the QP solver's own reported time (``qp_solver_ms``, what a
    solver's statistics give: the figure the paper quotes from its solver) over the steps
    whose QP needed the solver, all cars pooled: mean ≤ 0.04 ms ('about 0.04 ms on
    average') and p99 ≤ 0.08 ms ('less than 0.08 ms in the most critical cases'; the p99
    rather than the maximum, which a time-shared machine's preemptions dominate). A step
    whose unconstrained minimiser violates no row has no solver call (its 0 would make
    the mean meaningless): the share of such steps is in the details, and so is the back-end
    call's wall time (``qp_ms``: data in, Cholesky factor of H, row checks, the solver,
    the solution out), which is what the controller step pays. No step with a solver call:
    nothing measured, the claims do not pass."""
    v_all = pooled(runs, "qp_solver_ms")
    v = v_all[v_all > 0.0]
    w = pooled(runs, "qp_ms")
    if v.size == 0:
        stats = {"mean": None, "p99": None}
    else:
        stats = {"mean": float(v.mean()), "p99": float(np.percentile(v, 99))}
    detail = {"median_ms": _f(np.median(v)) if v.size else None,
              "max_ms": _f(v.max()) if v.size else None, "steps": int(v.size),
              "steps_total": int(v_all.size),
              "no_solver_call_fraction": _f(np.mean(v_all == 0.0)) if v_all.size else None,
              "wall_mean_ms": _f(w.mean()) if w.size else None,
              "wall_median_ms": _f(np.median(w)) if w.size else None,
              "wall_p99_ms": _f(np.percentile(w, 99)) if w.size else None,
              "note": "paper: MATLAB/Simulink on an AMD Ryzen 4500U; here: this machine, "
                      "the solver's reported time (0 on a step whose unconstrained "
                      "minimiser violates no row: no solver call); wall_*: the whole "
                      "back-end call"}
    out = []
    for cid, what, limit, stat in (
            ("qp-time-mean", "mean", PAPER_QP_MEAN_MS, "mean"),
            ("qp-time-critical", "p99", PAPER_QP_CRITICAL_MS, "p99")):
        m = stats[stat]
        out.append(Claim(id=cid, figure="Sec. IV", paper=PAPER["qp-time"], unit="ms",
                         claim=f"{what} of the QP solver's reported time on the steps "
                               f"that call it, every car of the Figs. 2–5 runs pooled, "
                               f"within the paper's figure",
                         measured=m, threshold=f"≤ {limit:g} ms",
                         passed=m is not None and m <= limit, detail=detail))
    return out
