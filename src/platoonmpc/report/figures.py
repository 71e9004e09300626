"""The report's own figures: what a claim's criterion measures, drawn over the run, and
the ablations' comparisons. Plain matplotlib Figures on Agg canvases (no pyplot state),
written atomically as PNG.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np

from ..records import write_atomic
from ..viz.figures import plt
from .claims import Claim

__all__ = ["save", "spacing_decay_figure", "lateral_transient_figure", "compare_figure",
           "overshoot_figure"]


def save(fig, path: Path) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_atomic(path, buf.getvalue())
    return path


def _window(ax, t0, t1, label):
    ax.axvspan(t0, t1, color="tab:blue", alpha=0.08, label=label)


def spacing_decay_figure(logs: Sequence[dict], d0: float, claim: Claim, path: Path) -> Path:
    """Fig. 2's criterion: the spacing-error envelope max_i |e_i|, its peak after the
    leader's speed change and the last third where it must have decayed."""
    t = np.asarray(logs[0]["t"], float)
    s = np.stack([np.asarray(g["s"], float) for g in logs])
    env = np.max(np.abs(s[:-1] - s[1:] - d0), axis=0)
    fig, ax = plt.subplots(figsize=(7.5, 3.0), layout="constrained")
    ax.plot(t, env, color="k", lw=1.2, label=r"envelope $\max_i |e_i|$")
    d = claim.detail
    if "peak_m" in d:
        ax.axvline(d["t_change_s"], color="0.4", ls=":", lw=1, label="leader's speed change")
        ax.axhline(d["peak_m"], color="tab:red", ls="--", lw=0.9, label="peak after it")
        _window(ax, d["late_from_s"], t[-1], "last third")
        ax.hlines(d["peak_m"] * d["factor"], d["late_from_s"], t[-1], color="tab:green",
                  lw=1.5, label=f"allowed: {d['factor']:g} × peak")
    ax.set_xlim(t[0], t[-1]); ax.set_xlabel("t [s]"); ax.set_ylabel("spacing error [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return save(fig, path)


def lateral_transient_figure(logs, baseline, claims: dict[str, Claim], path: Path) -> Path:
    """Fig. 3's criteria: Δv_y = v_y − v_y (no lane change) per car, the onset window
    around 37 s, the road geometry's bound and the late window."""
    t = np.asarray(logs[0]["t"], float)
    fig, ax = plt.subplots(figsize=(7.5, 3.4), layout="constrained")
    for i, (a, b) in enumerate(zip(logs, baseline)):
        ax.plot(t, np.asarray(a["vy"]) - np.asarray(b["vy"]), lw=1.1, label=f"car {i}",
                color=f"C{i % 10}")
    onset, bound, decay = (claims.get(k) for k in ("fig3-lane-change-onset",
                                                    "fig3-transient-bounded",
                                                    "fig3-transient-decays"))
    if onset is not None and onset.measured is not None:
        ax.axvline(onset.measured, color="k", ls=":", lw=1, label="onset (measured)")
    if bound is not None:
        r = bound.detail["road_geometry_peak_mps"]
        ax.axhline(r, color="tab:red", ls="--", lw=0.9, label="road geometry's peak |v_y|")
        ax.axhline(-r, color="tab:red", ls="--", lw=0.9)
    if decay is not None:
        _window(ax, decay.detail["late_from_s"], t[-1], "late window")
    ax.set_xlim(t[0], t[-1]); ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\Delta v_y$ [m/s]"); ax.grid(alpha=0.3)
    ax.set_title("lateral velocity the lane change causes (run minus run without it)",
                 fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return save(fig, path)


def compare_figure(panels: Sequence[tuple[str, str, Sequence[tuple[str, np.ndarray,
                                                               np.ndarray]]]],
                   title: str, path: Path) -> Path:
    """Panels of overlaid series on one time axis: ``[(heading, ylabel, [(label, t, y),
    ...]), ...]`` (an empty heading: none); ``title`` above the first panel."""
    fig, axes = plt.subplots(len(panels), 1, sharex=True, squeeze=False,
                             figsize=(7.5, 2.6 * len(panels) + 0.4), layout="constrained")
    for ax, (heading, ylabel, series) in zip(axes[:, 0], panels):
        for j, (label, t, y) in enumerate(series):
            ax.plot(t, y, lw=1.2, label=label, color=f"C{j}", ls=("-", "--", ":")[j % 3])
        ax.set_ylabel(ylabel); ax.grid(alpha=0.3)
        if heading:
            ax.text(0.01, 0.95, heading, transform=ax.transAxes, va="top", fontsize=8,
                    bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].set_title(title, fontsize=10)
    return save(fig, path)


def overshoot_figure(groups: dict[str, Sequence[float]], path: Path) -> Path:
    """Speed overshoot per follower, one bar group per follower, one bar per variant."""
    fig, ax = plt.subplots(figsize=(6.0, 3.0), layout="constrained")
    n = max(len(v) for v in groups.values())
    width = 0.8 / len(groups)
    for j, (name, vals) in enumerate(groups.items()):
        x = np.arange(1, len(vals) + 1) + (j - (len(groups) - 1) / 2) * width
        ax.bar(x, vals, width=width, label=name, color=f"C{j}")
    ax.set_xticks(np.arange(1, n + 1), [f"car {i}" for i in range(1, n + 1)])
    ax.set_ylabel(r"max $|v_x - v_{x,0}|$ [m/s]"); ax.grid(alpha=0.3, axis="y")
    ax.set_title("speed overshoot per follower after the leader settles", fontsize=10)
    ax.legend(fontsize=8)
    return save(fig, path)
