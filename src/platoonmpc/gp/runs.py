"""Residual data from closed-loop runs: the transitions a ``platoonmpc run`` recorded.

A run directory (written by ``platoonmpc run``) holds ``config.json`` (the resolved
configuration, with the controller's T_s) and ``timeseries.csv`` (the measured plant
state ``X, Y, phi, vx, vy, omega`` at every control step and the command ``D, delta``
applied over the following T_s). Consecutive rows are the transitions (x_k, u_k,
x_{k+1}) of eq. (3); the previous command u_{k−1} is the row before (zero for the first
row: the runner starts the plant's actuators at rest).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..vehicle.nominal import NominalModel
from .data import ResidualDataset
from .files import GPDataError

STATE_COLUMNS = ("X", "Y", "phi", "vx", "vy", "omega")
INPUT_COLUMNS = ("D", "delta")


def dataset_from_run(run_dir: str | Path, model: NominalModel) -> ResidualDataset:
    """Transitions of one recorded closed-loop run as a :class:`ResidualDataset`.

    Raises
    ------
    GPDataError
        If the directory is not a run, its columns are missing, or its control period
        differs from ``model.Ts``.
    """
    run_dir = Path(run_dir)
    try:
        cfg = json.loads((run_dir / "config.json").read_text())
        ts = np.genfromtxt(run_dir / "timeseries.csv", delimiter=",", names=True)
    except (OSError, ValueError) as err:
        raise GPDataError(f"{run_dir}: not a run directory of 'platoonmpc run' ({err})") from None
    missing = [c for c in STATE_COLUMNS + INPUT_COLUMNS if c not in (ts.dtype.names or ())]
    if missing:
        raise GPDataError(f"{run_dir}/timeseries.csv: missing columns {missing}")
    Ts = cfg.get("run", {}).get("controller", {}).get("Ts")
    if Ts is None or abs(Ts - model.Ts) > 1e-12:
        raise GPDataError(f"{run_dir}: control period {Ts} s differs from the nominal "
                          f"model's T_s = {model.Ts} s")
    x = np.column_stack([ts[c] for c in STATE_COLUMNS])
    u = np.column_stack([ts[c] for c in INPUT_COLUMNS])
    if len(x) < 2:
        raise GPDataError(f"{run_dir}: fewer than two recorded steps")
    u_prev = np.vstack([np.zeros((1, u.shape[1])), u[:-1]])
    scenario = cfg.get("run", {}).get("scenario", {})
    meta = {"source": "closed-loop run", "run": run_dir.name,
            "scenario": scenario.get("name"), "seed": scenario.get("seed")}
    return ResidualDataset.from_transitions(model, x[:-1], u[:-1], x[1:], meta,
                                            u_prev=u_prev[:-1])
