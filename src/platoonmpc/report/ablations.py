"""The comparisons the paper does not make: GP on vs off, RTI vs full NMPC, PF vs PLF vs
bidirectional graphs, ACC vs PLF — tables of the runs' metrics side by side.

Each function takes the report's runs (key → :class:`~platoonmpc.report.suite.Obtained`)
and returns a :class:`Table` (or None when a run it needs is not in the plan).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .claims import WARMUP_STEPS

__all__ = ["Table", "gp_table", "nmpc_table", "topology_table", "acc_table"]


@dataclass(frozen=True)
class Table:
    """Rows of figures under named columns; ``note`` says how they were measured."""

    id: str
    title: str
    columns: list[str]
    rows: list[tuple[str, list]]
    note: str = ""
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"id": self.id, "title": self.title, "columns": self.columns,
                "rows": [{"label": lab, "values": vals} for lab, vals in self.rows],
                "note": self.note, **self.extra}


def _max(v):
    v = [x for x in (v or []) if x is not None]
    return max(v) if v else None


_PLATOON_ROWS = (
    ("collisions", lambda m: m["collisions"]),
    ("min CoG gap [m]", lambda m: m["min_gap_cog_m"]),
    ("spacing error max, worst follower [m]", lambda m: _max(m["spacing_error_max_m"])),
    ("spacing error, last 10 s, max [m]", lambda m: m["spacing_error_final_max_m"]),
    ("string stability ratio", lambda m: m["string_stability_ratio"]),
    ("contouring max [mm]", lambda m: 1e3 * m["contouring_max_m"]),
    ("lane violations", lambda m: m["lane_violations"]),
    ("friction violations", lambda m: m["friction_violations"]),
    ("QP failures", lambda m: m["qp_failures"]),
    ("speed overshoot, last follower [m/s]",
     lambda m: (m.get("speed_overshoot_mps") or [None])[-1]),
    ("controller step median / p99 [ms]",
     lambda m: f"{m['step_ms_median']:.3f} / {m['step_ms_p99']:.3f}"),
)


def _metric_rows(metrics: list[dict], rows=_PLATOON_ROWS) -> list[tuple[str, list]]:
    return [(label, [fn(m) for m in metrics]) for label, fn in rows]


def gp_table(runs: dict) -> Table | None:
    """GP off vs on, per scenario with both variants (``key`` and ``key-gp``; the
    lane change's baseline without the manoeuvre left out)."""
    pairs = [k for k in runs if not k.endswith(("-gp", "-none")) and k + "-gp" in runs]
    if not pairs:
        return None
    cols, metrics = [], []
    for k in pairs:
        cols += [f"{k} GP off", f"{k} GP on"]
        metrics += [runs[k].run.metrics, runs[k + "-gp"].run.metrics]
    return Table("gp", "GP residual model: off vs on", cols, _metric_rows(metrics),
                 note="the same scenario and seed, the controller with and without the "
                      "GP mean, covariance propagation and tightening (docs/gp.md)")


def _stats(logs, key):
    v = np.concatenate([np.asarray(g[key], float)[WARMUP_STEPS:] for g in logs])
    return float(np.median(v)), float(np.percentile(v, 99)), float(v.max())


def nmpc_table(runs: dict) -> Table | None:
    """RTI (one QP a step) vs the NLP solved to convergence (IPOPT), the same short run:
    step times, tracking and how far the two closed loops are apart."""
    a, b = runs.get("speed-change-2cars-rti"), runs.get("speed-change-2cars-nmpc")
    if a is None or b is None:
        return None
    la, lb = a.run.logs(), b.run.logs()
    ma, mb = a.run.metrics, b.run.metrics
    rows = []
    sa, sb = _stats(la, "step_ms"), _stats(lb, "step_ms")
    for i, name in enumerate(("median", "p99", "max")):
        rows.append((f"controller step {name} [ms]", [sa[i], sb[i]]))
    rows += [("contouring RMS, worst car [mm]", [1e3 * ma["contouring_rms_m"],
                                                 1e3 * mb["contouring_rms_m"]]),
             ("min CoG gap [m]", [ma["min_gap_cog_m"], mb["min_gap_cog_m"]]),
             ("spacing error max [m]", [_max(ma["spacing_error_max_m"]),
                                        _max(mb["spacing_error_max_m"])])]
    dvx = max(float(np.max(np.abs(np.asarray(x["vx"]) - np.asarray(y["vx"]))))
              for x, y in zip(la, lb))
    gap = lambda logs: np.asarray(logs[0]["s"]) - np.asarray(logs[1]["s"])  # noqa: E731
    dgap = float(np.max(np.abs(gap(la) - gap(lb))))
    dec = max(float(np.max(np.abs(np.asarray(x["e_c"]) - np.asarray(y["e_c"]))))
              for x, y in zip(la, lb))
    speed = sb[0] / sa[0] if sa[0] > 0 else None
    return Table("nmpc", "RTI (one QP per step) vs full NMPC (IPOPT to convergence)",
                 ["RTI", "NMPC"], rows,
                 note=f"{len(la)} cars, {a.run.config.scenario.duration_s:g} s of "
                      f"plf-speed-change; first {WARMUP_STEPS} steps of each car left out "
                      "of the step statistics",
                 extra={"difference": {"max_abs_vx_mps": dvx, "max_abs_gap_m": dgap,
                                       "max_abs_e_c_m": dec, "step_median_ratio": speed}})


def topology_table(runs: dict) -> Table | None:
    """PF vs PLF vs bidirectional on Fig. 2's run: spacing errors, string stability."""
    keys = [("PF", "plf-speed-change-pf"), ("PLF", "plf-speed-change"),
            ("BD", "plf-speed-change-bd")]
    have = [(n, runs[k]) for n, k in keys if k in runs]
    if len(have) < 2:
        return None
    ms = [o.run.metrics for _, o in have]
    rows = _metric_rows(ms, _PLATOON_ROWS[:5])
    rows.append(("spacing error max per follower [m]",
                 [", ".join(f"{v:.3f}" for v in m["spacing_error_max_m"]) for m in ms]))
    rows.append(("spacing error RMS per follower [m]",
                 [", ".join(f"{v:.3f}" for v in m["spacing_error_rms_m"]) for m in ms]))
    return Table("topology", "V2V graph: predecessor following (PF), leader-predecessor "
                 "following (PLF), bidirectional (BD)", [n for n, _ in have], rows,
                 note="Fig. 2's scenario (leader 22 → 15 m/s), d0 = 14 m, the graph's "
                      "weights as eq. (2) defines them; string stability ratio: max over "
                      "followers of ‖e_i‖/‖e_(i−1)‖ (< 1: errors shrink down the string)")


def acc_table(runs: dict) -> Table | None:
    """ACC (Fig. 5) vs PLF (Fig. 2), the same leader profile."""
    a, p = runs.get("acc-speed-change"), runs.get("plf-speed-change")
    if a is None or p is None:
        return None
    ma, mp = a.run.metrics, p.run.metrics
    rows = [(f"speed overshoot, car {i + 1} [m/s]", [x, y]) for i, (x, y) in
            enumerate(zip(ma["speed_overshoot_mps"], mp["speed_overshoot_mps"]))]
    rows += [("min CoG gap [m]", [ma["min_gap_cog_m"], mp["min_gap_cog_m"]]),
             ("collisions", [ma["collisions"], mp["collisions"]]),
             ("time in ACC, all followers [s]",
              [sum(r["acc"] for r in ma["regime_time_s"][1:]),
               sum(r["acc"] for r in mp["regime_time_s"][1:])])]
    return Table("acc", "ACC fallback (radar + predecessor KF) vs PLF (V2V preview)",
                 ["ACC", "PLF"], rows,
                 note="leader 22 → 15 m/s at 10 s in both; ACC gaps d_min + 1.2 v, PLF "
                      "d0 = 14 m; overshoot: max |v_x − v_x,leader| after the leader's "
                      "reference settles")
