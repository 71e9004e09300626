"""Training a :class:`SparseGP` on a residual dataset, and its held-out evaluation.

The evaluation is the evidence of the GP's value for the predictor (3)/(5): on data the
GP was not trained on, the one-step velocity prediction error of the nominal model is
the residual y itself, that of the GP-corrected model is y − μ_GP(z); calibration is the
share of residuals inside μ ± 2σ with σ² the predictive variance (GP + learnt noise).
"""

from __future__ import annotations

import hashlib

import numpy as np

from .data import ResidualDataset
from .files import GPModelError
from .settings import TrainConfig
from .sparse import OUTPUT_NAMES, SparseGP


def train(data: ResidualDataset, config: TrainConfig = TrainConfig()) -> SparseGP:
    """Fit a :class:`SparseGP` to ``data``; the model records the data's provenance."""
    gp = SparseGP(**config.model_dump())
    meta = {"nominal": data.metadata.get("nominal"), "train_config": config.model_dump(),
            "dataset": {k: v for k, v in data.metadata.items() if k not in ("nominal", "versions")},
            "dataset_sha256": dataset_digest(data)}
    return gp.fit(data.regressors(gp.regressor), data.targets, metadata=meta)


def dataset_digest(data: ResidualDataset) -> str:
    """SHA-256 of a dataset's transitions and targets (float64), to recognise it later."""
    h = hashlib.sha256()
    for arr in (data.x, data.u, data.u_prev, data.x_next, data.targets):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    return h.hexdigest()


def evaluate(gp: SparseGP, data: ResidualDataset) -> dict:
    """Held-out one-step metrics per output (v_x, v_y, ω).

    Returns
    -------
    dict
        ``rmse_nominal``, ``rmse_gp`` [m/s, m/s, rad/s per step], ``rmse_reduction``
        (1 − rmse_gp/rmse_nominal), ``coverage_2sigma`` (share of |y − μ| ≤ 2σ), each a
        list of 3 floats, plus ``outputs``, ``n`` and ``regressor``.

    Raises
    ------
    GPModelError
        If the model and the data were made with different nominal models.
    """
    want, got = data.metadata.get("nominal"), gp.metadata_.get("nominal")
    if want != got:
        raise GPModelError(f"model was trained for nominal model {got}, but the data's "
                           f"residuals are relative to {want}")
    mean, var = gp.predict(data.regressors(gp.regressor), include_noise=True)
    err = data.targets - mean
    rmse_nom = np.sqrt(np.mean(data.targets**2, axis=0))
    rmse_gp = np.sqrt(np.mean(err**2, axis=0))
    cover = np.mean(np.abs(err) <= 2.0 * np.sqrt(var), axis=0)
    return {"outputs": list(OUTPUT_NAMES), "n": len(data), "regressor": gp.regressor,
            "rmse_nominal": rmse_nom.tolist(), "rmse_gp": rmse_gp.tolist(),
            "rmse_reduction": (1.0 - rmse_gp / rmse_nom).tolist(),
            "coverage_2sigma": cover.tolist()}
