"""Figures of a single-car run: path on the road, e_c, speed, inputs, QP time histogram."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..records import write_atomic  # noqa: E402


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def run_figures(log: dict, reference, out: Path) -> list[Path]:
    """Write ``path.png``, ``contouring.png``, ``speed.png``, ``inputs.png``, ``qp_time.png``."""
    t = log["t"]
    s = np.linspace(0, reference.length, 2000)
    pl, pr = reference.borders(s)
    files = []
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(pl[:, 0], pl[:, 1], "k-", lw=0.8, label="lane borders")
    ax.plot(pr[:, 0], pr[:, 1], "k-", lw=0.8)
    ax.plot(log["X"], log["Y"], "C1", lw=1.2, label="car (CoG)")
    ax.set_aspect("equal"); ax.set_xlabel("X [m]"); ax.set_ylabel("Y [m]"); ax.legend()
    files.append(out / "path.png"); _save(fig, files[-1])
    for name, keys, ylabel in (("contouring", ("e_c",), "e_c [m]"),
                               ("speed", ("vx", "v_ref", "v_theta"), "speed [m/s]"),
                               ("inputs", ("D", "delta"), "D [-], δ [rad]")):
        fig, ax = plt.subplots(figsize=(7, 3))
        for k in keys:
            ax.plot(t, log[k], label=k)
        ax.set_xlabel("t [s]"); ax.set_ylabel(ylabel); ax.grid(alpha=0.3); ax.legend()
        files.append(out / f"{name}.png"); _save(fig, files[-1])
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.hist(log["qp_ms"], bins=50, color="C2")
    ax.set_xlabel("QP time [ms]"); ax.set_ylabel("steps")
    files.append(out / "qp_time.png"); _save(fig, files[-1])
    return files
