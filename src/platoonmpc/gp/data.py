"""Residual datasets of the GP-augmented predictor, paper eqs. (3)–(4).

The GP learns the velocity part of the one-step model mismatch,

    y = B_d⁺ (x⁺_plant − f_nom(x, u)),

with B_d (6×3) selecting (v_x, v_y, ω), on one of two regressors (:data:`REGRESSORS`):

* ``"paper"`` — z = [v_x, v_y, ω, D, δ] (eq. 4);
* ``"lagged"`` — z = [v_x, v_y, ω, D, δ, D_prev, δ_prev]: eq. (4) plus the command
  applied over the previous step. The plant's first-order actuator lags make the
  residual depend on the command change, which eq. (4) cannot see; the MPC already
  carries u_prev in its OCP state ξ = [x; u_prev], so nothing else is needed online.

A :class:`ResidualDataset` holds transitions (x, u_prev, u, x⁺) from any source —
excitation runs (:mod:`platoonmpc.gp.excitation`) or closed-loop MPC logs — and their
targets y; :meth:`ResidualDataset.regressors` gives z of either kind.

File (``.npz``, envelope of :mod:`platoonmpc.gp.files`): header ``format =
"platoonmpc-gp-dataset"``, ``version = 2``, ``metadata`` (plant parameters, seeds,
nominal-model fingerprint, library versions, per-run provenance); arrays
``targets (n, 3)``, ``x (n, 6)``, ``u (n, 2)``, ``u_prev (n, 2)``, ``x_next (n, 6)``.
Version-1 files (no ``u_prev``) are refused with a message to re-collect them.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..records import software_versions
from ..vehicle.nominal import NU, NX, NominalModel
from .files import GPDataError, read_npz, write_npz_atomic
from .settings import REGRESSORS

B_D = np.vstack([np.zeros((3, 3)), np.eye(3)])
"""Residual selector B_d of eq. (3): (v_x, v_y, ω) rows of the 6-state."""
FORMAT = "platoonmpc-gp-dataset"
VERSION = 2


def nominal_fingerprint(model: NominalModel) -> dict[str, Any]:
    """What a residual depends on in the nominal model: parameter hash, T_s [s], n_sub.

    Stored in datasets and models; :meth:`SparseGP.load` compares it (``expect=``).
    """
    blob = json.dumps(model.params.model_dump(), sort_keys=True).encode()
    return {"params_sha256": hashlib.sha256(blob).hexdigest(), "Ts": model.Ts,
            "n_sub": model.n_sub}


def check_kind(kind: str) -> str:
    """``kind`` if it is a key of :data:`REGRESSORS`, else ``ValueError`` naming them."""
    if kind not in REGRESSORS:
        raise ValueError(f"unknown GP regressor {kind!r}; expected one of {sorted(REGRESSORS)}")
    return kind


def regressors(x: np.ndarray, u: np.ndarray, u_prev: np.ndarray | None = None,
               kind: str = "paper") -> np.ndarray:
    """GP regressors z (n, 5 or 7) from states (n, 6), inputs (n, 2), previous inputs (n, 2).

    ``kind="paper"``: z = [v_x, v_y, ω, D, δ] (eq. 4); ``kind="lagged"``: also
    [D_prev, δ_prev] (``u_prev`` required).
    """
    z = [np.asarray(x, float)[:, 3:6], np.asarray(u, float)[:, :2]]
    if check_kind(kind) == "lagged":
        if u_prev is None:
            raise ValueError("the 'lagged' regressor needs u_prev")
        z.append(np.asarray(u_prev, float)[:, :2])
    return np.hstack(z)


def residual_targets(model: NominalModel, x, u, x_next) -> np.ndarray:
    """y = B_d⁺ (x⁺ − f_nom(x, u)) (n, 3) [m/s, m/s, rad/s per step of ``model.Ts``]."""
    x = np.asarray(x, float)
    pred = model.step_batch(x.T, np.asarray(u, float).T).T
    return (np.asarray(x_next, float) - pred) @ B_D


@dataclass
class ResidualDataset:
    """Transitions (x, u_prev, u, x⁺) and their GP targets.

    Attributes
    ----------
    x, u, u_prev, x_next : ndarray (n, 6), (n, 2), (n, 2), (n, 6)
        States before, inputs held over T_s, the inputs held over the step before (the
        actuators' history), states after (m, rad, m/s, rad/s).
    targets : ndarray (n, 3)
        Residuals B_d⁺(x⁺ − f_nom(x, u)) (eq. 3).
    metadata : dict
        JSON-serialisable provenance.
    """

    x: np.ndarray
    u: np.ndarray
    u_prev: np.ndarray
    x_next: np.ndarray
    targets: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.x)
        for name, cols in (("x", NX), ("u", NU), ("u_prev", NU), ("x_next", NX), ("targets", 3)):
            arr = getattr(self, name)
            if arr.shape != (n, cols):
                raise GPDataError(f"dataset array '{name}' has shape {arr.shape}, "
                                  f"expected ({n}, {cols})")
            if not np.all(np.isfinite(arr)):
                raise GPDataError(f"dataset array '{name}' contains NaN or infinite values")

    def __len__(self) -> int:
        return len(self.x)

    def regressors(self, kind: str) -> np.ndarray:
        """GP regressors z of ``kind`` (:data:`REGRESSORS`) for every transition."""
        return regressors(self.x, self.u, self.u_prev, kind)

    @classmethod
    def from_transitions(cls, model: NominalModel, x, u, x_next,
                         metadata: dict[str, Any] | None = None, *,
                         u_prev) -> "ResidualDataset":
        """Build a dataset from arrays of transitions (e.g. one closed-loop MPC run).

        Parameters
        ----------
        model : NominalModel
            The controller's nominal model f_nom (its T_s must be the transitions' step).
        x, u, x_next : array-like (n, 6), (n, 2), (n, 6)
            Consecutive measured states, the inputs applied between them, next states.
        metadata : dict, optional
            Provenance; the nominal fingerprint and library versions are added.
        u_prev : array-like (n, 2)
            The input applied over the step before each transition (for the first one of
            a run, the actuator state the plant started from).
        """
        x, u, u_prev, x_next = (np.atleast_2d(np.asarray(a, float))
                                for a in (x, u, u_prev, x_next))
        n = len(x)
        if not (x.shape[1:] == (NX,) and u.shape == (n, NU) and u_prev.shape == (n, NU)
                and x_next.shape == x.shape):
            raise GPDataError(f"transitions must be x (n, {NX}), u (n, {NU}), u_prev (n, {NU}), "
                              f"x_next (n, {NX}); got {x.shape}, {u.shape}, {u_prev.shape}, "
                              f"{x_next.shape}")
        meta = {**(metadata or {}), "nominal": nominal_fingerprint(model),
                "versions": software_versions()}
        return cls(x, u, u_prev, x_next, residual_targets(model, x, u, x_next), meta)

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
                     for a in _ARRAYS), meta)

    def save(self, path: str | Path) -> Path:
        """Write the dataset (``.npz``, format in the module docstring), atomically."""
        header = {"format": FORMAT, "version": VERSION, "metadata": self.metadata}
        return write_npz_atomic(path, header, {a: getattr(self, a) for a in _ARRAYS})

    @classmethod
    def load(cls, path: str | Path) -> "ResidualDataset":
        """Read a dataset written by :meth:`save`; :class:`GPDataError` names any problem."""
        header, a = read_npz(path, FORMAT, VERSION, dict.fromkeys(_ARRAYS, 2), GPDataError,
                             hint={1: "it has no u_prev; re-collect it with 'platoonmpc gp "
                                      "collect'"})
        try:
            return cls(*(a[k] for k in _ARRAYS), header.get("metadata", {}))
        except GPDataError as err:
            raise GPDataError(f"{path}: {err}") from None


_ARRAYS = ("x", "u", "u_prev", "x_next", "targets")  # constructor order
