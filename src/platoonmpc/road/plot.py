"""Plan-view drawing of a road (matplotlib, no pyplot state)."""

from __future__ import annotations

import numpy as np

from .road import Road

_TICK_STEPS = (50.0, 100.0, 250.0, 500.0, 1000.0, 2500.0, 5000.0)


def tick_step(length: float, max_ticks: int = 12) -> float:
    """Spacing [m] of the progress ticks: 250 m for roads of a few km."""
    return next((d for d in _TICK_STEPS if length / d <= max_ticks), _TICK_STEPS[-1])


def plot_road(road: Road, ax, *, step: float = 1.0) -> None:
    """Draw ``road`` on the matplotlib axes ``ax``.

    Carriageway edges (solid), lane separators (dashed), centre line (thin), the merging
    branch and merge area (highlighted), progress ticks every :func:`tick_step` metres;
    equal aspect. ``step`` [m] is the sampling of the drawn lines.
    """
    c = road.centerline
    s = np.linspace(0.0, c.length, max(int(c.length / step), 2) + 1)
    f = c.frame(s)
    w = road.lane_width
    for k in range(road.lanes + 1):
        off = (k - 0.5 * road.lanes) * w
        line = f.xy + off * f.normal
        edge = k in (0, road.lanes)
        ax.plot(line[:, 0], line[:, 1], color="0.15" if edge else "0.55",
                lw=1.2 if edge else 0.7, ls="-" if edge else (0, (6, 6)))
    ax.plot(f.xy[:, 0], f.xy[:, 1], color="tab:blue", lw=0.6, alpha=0.6,
            label="centre line")
    if road.merge is not None:
        m = road.merge
        b = m.branch_xy
        ax.plot(b[:, 0], b[:, 1], color="tab:orange", lw=2.5, label="merging branch")
        inside = (s >= m.s_start) & (s <= m.s_end)
        edge = (f.p_right if m.side == "right" else f.p_left)[inside]
        ax.plot(edge[:, 0], edge[:, 1], color="tab:red", lw=3.0, alpha=0.7,
                label=f"merge area {m.s_start:g}-{m.s_end:g} m")
    d = tick_step(c.length)
    ticks = np.arange(0.0, c.length + 1e-9, d)
    if c.closed:                      # the last tick would sit on top of "0 m"
        ticks = ticks[ticks < c.length - 0.5 * d]
    tf = c.frame(ticks)
    reach = 0.5 * road.lanes * w
    for sv, p, n in zip(ticks, tf.xy, tf.normal):
        a, b = p + reach * n, p + (reach + 0.02 * d) * n
        ax.plot([a[0], b[0]], [a[1], b[1]], color="0.2", lw=0.8)
        ax.annotate(f"{sv:g} m", b, fontsize=7, ha="center", va="center",
                    xytext=(0.03 * d * n[0], 0.03 * d * n[1]), textcoords="offset points")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{road.name}: {c.length:.0f} m, {road.lanes} x {w:g} m lanes")
    ax.legend(loc="best", fontsize=8)
