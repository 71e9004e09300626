"""Residual datasets of the GP-augmented predictor, paper eqs. (3)–(4).

The GP learns the velocity part of the one-step model mismatch,

    y = B_d⁺ (x⁺_plant − f_nom(x, u)),   z = [v_x, v_y, ω, D, δ] = S [x; u]  (eq. 4),

with B_d (6×3) selecting (v_x, v_y, ω). A :class:`ResidualDataset` holds transitions
(x, u, x⁺) from any source — excitation runs (:mod:`platoonmpc.gp.excitation`) or
closed-loop MPC logs — and their z, y; :meth:`ResidualDataset.from_transitions` turns
arrays of x, u, x⁺ into a dataset, :meth:`ResidualDataset.concat` appends runs.

File (``.npz``, envelope of :mod:`platoonmpc.gp.files`): header ``format =
"platoonmpc-gp-dataset"``, ``version = 1``, ``metadata`` (plant parameters, seeds,
nominal-model fingerprint, library versions, per-run provenance); arrays ``z (n, 5)``,
``targets (n, 3)``, ``x (n, 6)``, ``u (n, 2)``, ``x_next (n, 6)``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..vehicle.nominal import NU, NX, NominalModel
from .files import GPDataError, read_npz, software_versions, write_npz_atomic

B_D = np.vstack([np.zeros((3, 3)), np.eye(3)])
"""Residual selector B_d of eq. (3): (v_x, v_y, ω) rows of the 6-state."""
FORMAT = "platoonmpc-gp-dataset"
VERSION = 1


def nominal_fingerprint(model: NominalModel) -> dict[str, Any]:
    """What a residual depends on in the nominal model: parameter hash, T_s [s], n_sub.

    Stored in datasets and models; :meth:`SparseGP.load` compares it (``expect=``).
    """
    blob = json.dumps(model.params.model_dump(), sort_keys=True).encode()
    return {"params_sha256": hashlib.sha256(blob).hexdigest(), "Ts": model.Ts,
            "n_sub": model.n_sub}


def regressors(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """z = [v_x, v_y, ω, D, δ] (eq. 4) from states ``x`` (n, 6) and inputs ``u`` (n, 2)."""
    return np.hstack([np.asarray(x, float)[:, 3:6], np.asarray(u, float)[:, :2]])


def residual_targets(model: NominalModel, x, u, x_next) -> np.ndarray:
    """y = B_d⁺ (x⁺ − f_nom(x, u)) (n, 3) [m/s, m/s, rad/s per step of ``model.Ts``]."""
    x = np.asarray(x, float)
    pred = model.step_batch(x.T, np.asarray(u, float).T).T
    return (np.asarray(x_next, float) - pred) @ B_D


@dataclass
class ResidualDataset:
    """Transitions (x, u, x⁺) and their GP regressors/targets.

    Attributes
    ----------
    x, u, x_next : ndarray (n, 6), (n, 2), (n, 6)
        States before, inputs held over T_s, states after (m, rad, m/s, rad/s).
    z, targets : ndarray (n, 5), (n, 3)
        Regressors (eq. 4) and residuals B_d⁺(x⁺ − f_nom).
    metadata : dict
        JSON-serialisable provenance.
    """

    x: np.ndarray
    u: np.ndarray
    x_next: np.ndarray
    z: np.ndarray
    targets: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.x)
        for name, cols in (("x", NX), ("u", NU), ("x_next", NX), ("z", 5), ("targets", 3)):
            arr = getattr(self, name)
            if arr.shape != (n, cols):
                raise GPDataError(f"dataset array '{name}' has shape {arr.shape}, "
                                  f"expected ({n}, {cols})")
            if not np.all(np.isfinite(arr)):
                raise GPDataError(f"dataset array '{name}' contains NaN or infinite values")

    def __len__(self) -> int:
        return len(self.x)

    @classmethod
    def from_transitions(cls, model: NominalModel, x, u, x_next,
                         metadata: dict[str, Any] | None = None) -> "ResidualDataset":
        """Build a dataset from arrays of transitions (e.g. one closed-loop MPC run).

        Parameters
        ----------
        model : NominalModel
            The controller's nominal model f_nom (its T_s must be the transitions' step).
        x, u, x_next : array-like (n, 6), (n, 2), (n, 6)
            Consecutive measured states, the inputs applied between them, next states.
        metadata : dict, optional
            Provenance; the nominal fingerprint and library versions are added.
        """
        x, u, x_next = (np.atleast_2d(np.asarray(a, float)) for a in (x, u, x_next))
        if not (x.shape[1:] == (NX,) and u.shape == (len(x), NU) and x_next.shape == x.shape):
            raise GPDataError(f"transitions must be x (n, {NX}), u (n, {NU}), x_next (n, {NX}); "
                              f"got {x.shape}, {u.shape}, {x_next.shape}")
        meta = {**(metadata or {}), "nominal": nominal_fingerprint(model),
                "versions": software_versions()}
        return cls(x, u, x_next, regressors(x, u), residual_targets(model, x, u, x_next), meta)

    @classmethod
    def concat(cls, parts: list["ResidualDataset"]) -> "ResidualDataset":
        """Append datasets (same nominal model); metadata lists each part's under ``runs``."""
        if not parts:
            raise GPDataError("nothing to concatenate")
        nominal = {json.dumps(p.metadata.get("nominal"), sort_keys=True) for p in parts}
        if len(nominal) > 1:
            raise GPDataError("datasets were computed with different nominal models")
        runs = [r for p in parts for r in p.metadata.get("runs", [p.metadata])]
        meta = {"nominal": parts[0].metadata.get("nominal"), "versions": software_versions(),
                "runs": [{k: v for k, v in r.items() if k not in ("nominal", "versions")}
                         for r in runs]}
        return cls(*(np.concatenate([getattr(p, a) for p in parts])
                     for a in ("x", "u", "x_next", "z", "targets")), meta)

    def save(self, path: str | Path) -> Path:
        """Write the dataset (``.npz``, format in the module docstring), atomically."""
        header = {"format": FORMAT, "version": VERSION, "metadata": self.metadata}
        return write_npz_atomic(path, header, {"z": self.z, "targets": self.targets, "x": self.x,
                                               "u": self.u, "x_next": self.x_next})

    @classmethod
    def load(cls, path: str | Path) -> "ResidualDataset":
        """Read a dataset written by :meth:`save`; :class:`GPDataError` names any problem."""
        header, a = read_npz(path, FORMAT, VERSION,
                             {"z": 2, "targets": 2, "x": 2, "u": 2, "x_next": 2}, GPDataError)
        try:
            return cls(a["x"], a["u"], a["x_next"], a["z"], a["targets"], header.get("metadata", {}))
        except GPDataError as err:
            raise GPDataError(f"{path}: {err}") from None
