"""Campaign plots: the smallest gap and the time in each GDU regime against the V2V loss
rate, from a campaign's result table.

The table is the Parquet dataset ``CAMPAIGN_DIR/results/`` of ``platoonmpc campaign``,
one row per run, with ``status`` ("ok" / "failed"), ``min_gap_cog_m``, ``d_safe_m``,
``collisions``, ``lane_violations``, ``regime_operational_s``, ``regime_degraded_s``,
``regime_acc_s`` (summed over followers) and, when the campaign sweeps them,
``param_loss`` (mean loss rate, 0..1) and ``param_gp``. Only ``ok`` rows are plotted.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..viz.platoon import REGIMES
from .figures import save

__all__ = ["CampaignSummary", "read_results", "loss_bins", "regime_shares", "campaign_plots",
           "REQUIRED"]

REQUIRED = ("status", "min_gap_cog_m", "d_safe_m", "regime_operational_s",
            "regime_degraded_s", "regime_acc_s")
"""Columns the plots need (``param_loss`` too, for anything against the loss rate)."""
REGIME_COLUMNS = {"regime_operational_s": 0, "regime_degraded_s": 1, "regime_acc_s": 2}
MAX_DISTINCT = 12
"""Up to this many distinct loss rates are plotted each on its own; more are binned."""
BINS = 10


@dataclass
class CampaignSummary:
    """What the page says about a campaign: counts, worst figures and the figures drawn
    (relative to the report folder); ``message`` when nothing could be plotted."""

    source: str
    runs: int = 0
    ok: int = 0
    failed: int = 0
    collisions: int | None = None
    lane_violations: int | None = None
    min_gap_m: float | None = None
    figures: list[str] = field(default_factory=list)
    message: str = ""

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def read_results(campaign_dir: str | Path):
    """The campaign's result table (a :class:`pandas.DataFrame`).

    Raises
    ------
    ConfigError
        The folder has no readable ``results/`` table, or it lacks a needed column
        (naming ``--campaign`` and the column).
    """
    import pandas as pd

    path = Path(campaign_dir) / "results"
    if not path.exists():
        raise ConfigError(f"--campaign {campaign_dir}: no results/ table in it (run "
                          "'platoonmpc campaign' first)")
    try:
        df = pd.read_parquet(path)
    except Exception as err:  # pyarrow raises several types for a malformed dataset
        raise ConfigError(f"--campaign {campaign_dir}: cannot read {path} ({err})") from None
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise ConfigError(f"--campaign {campaign_dir}: results table lacks columns "
                          f"{missing}")
    return df


def loss_bins(loss: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bin index per row and the bins' centres: each distinct loss rate its own bin up to
    :data:`MAX_DISTINCT` of them, else :data:`BINS` equal-width bins (centre: the mean
    loss rate of the bin's rows)."""
    loss = np.asarray(loss, float)
    values = np.unique(loss)
    if values.size <= MAX_DISTINCT:
        return np.searchsorted(values, loss), values
    edges = np.linspace(values[0], values[-1], BINS + 1)
    idx = np.clip(np.searchsorted(edges, loss, side="right") - 1, 0, BINS - 1)
    used = np.unique(idx)
    remap = {b: i for i, b in enumerate(used)}
    idx = np.array([remap[b] for b in idx])
    return idx, np.array([loss[idx == i].mean() for i in range(used.size)])


def _groups(df):
    """(label, frame) per GP setting when the campaign varies it, else one group."""
    if "param_gp" in df.columns and df["param_gp"].nunique(dropna=False) > 1:
        return [(f"GP {'on' if bool(v) else 'off'}", df[df["param_gp"] == v])
                for v in sorted(df["param_gp"].dropna().unique())]
    return [("", df)]


def _per_bin(frame, column: str):
    idx, centres = loss_bins(frame["param_loss"].to_numpy())
    vals = frame[column].to_numpy(float)
    return centres, [vals[idx == i] for i in range(centres.size)]


def min_gap_figure(df, path: Path) -> Path:
    """Smallest CoG gap per run against the loss rate: median and quartiles per bin, the
    bin's worst run, and d_safe."""
    from ..viz.figures import plt

    fig, ax = plt.subplots(figsize=(7.0, 3.4), layout="constrained")
    for j, (label, frame) in enumerate(_groups(df)):
        x, groups = _per_bin(frame, "min_gap_cog_m")
        med = np.array([np.median(g) for g in groups])
        lo = med - np.array([np.percentile(g, 25) for g in groups])
        hi = np.array([np.percentile(g, 75) for g in groups]) - med
        ax.errorbar(100 * x, med, yerr=[lo, hi], color=f"C{j}", marker="o", ms=4,
                    capsize=3, label=f"median, quartiles {label}".strip())
        ax.plot(100 * x, [g.min() for g in groups], color=f"C{j}", ls=":", marker="v",
                ms=4, label=f"worst run {label}".strip())
    for k, d in enumerate(np.unique(df["d_safe_m"].to_numpy(float))):
        ax.axhline(d, color="tab:red", ls="--", lw=1.0,
                   label=r"$d_\mathrm{safe}$" if k == 0 else None)
    ax.set_xlabel("mean V2V loss rate [%]"); ax.set_ylabel("smallest CoG gap of a run [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return save(fig, path)


def regime_shares(df):
    """Each run's time in each regime as a share [%] of its followers' total time (runs
    of different platoon sizes and durations compare)."""
    cols = list(REGIME_COLUMNS)
    total = df[cols].sum(axis=1).to_numpy(float)
    out = df.copy()
    for c in cols:
        out[c] = 100 * df[c].to_numpy(float) / np.where(total > 0, total, np.nan)
    return out


def regime_figure(df, path: Path) -> Path:
    """Mean share of the followers' time in each GDU regime against the loss rate."""
    from ..viz.figures import plt

    fig, ax = plt.subplots(figsize=(7.0, 3.4), layout="constrained")
    for j, (label, frame) in enumerate(_groups(regime_shares(df))):
        for col, code in REGIME_COLUMNS.items():
            x, groups = _per_bin(frame, col)
            name, colour = REGIMES[code]
            ax.plot(100 * x, [np.nanmean(g) for g in groups], color=colour, marker="os"[j % 2],
                    ms=5 - j, ls=("-", "--", ":")[j % 3], label=f"{name} {label}".strip())
    ax.set_xlabel("mean V2V loss rate [%]")
    ax.set_ylabel("share of follower time [%]")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return save(fig, path)


def campaign_plots(campaign_dir: str | Path, out: Path, rel: str = "figures") -> CampaignSummary:
    """Read the campaign's table and draw its plots into ``out`` (the figures folder;
    ``rel`` is its path relative to the page)."""
    df = read_results(campaign_dir)
    ok = df[df["status"] == "ok"]
    s = CampaignSummary(source=str(campaign_dir), runs=int(len(df)), ok=int(len(ok)),
                        failed=int((df["status"] != "ok").sum()))
    if len(ok):
        for name in ("collisions", "lane_violations"):
            if name in ok.columns:
                setattr(s, name, int(ok[name].fillna(0).sum()))
        gaps = ok["min_gap_cog_m"].dropna()
        s.min_gap_m = float(gaps.min()) if len(gaps) else None
    if "param_loss" not in df.columns:
        s.message = ("the campaign's table has no param_loss column (the campaign did not "
                     "vary the loss rate): nothing to plot against it")
        return s
    ok = ok.dropna(subset=["param_loss", "min_gap_cog_m", *REGIME_COLUMNS])
    if not len(ok):
        s.message = "no successful run with a loss rate and a gap: nothing to plot"
        return s
    min_gap_figure(ok, out / "campaign_min_gap.png")
    regime_figure(ok, out / "campaign_regimes.png")
    s.figures = [f"{rel}/campaign_min_gap.png", f"{rel}/campaign_regimes.png"]
    return s
