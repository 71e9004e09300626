"""GP residual model of the GP-augmented predictor (paper eqs. 3–8).

* :mod:`~platoonmpc.gp.sparse` — :class:`SparseGP`: sparse GP (FITC/DTC, SE-ARD kernel,
  inducing points) on the ``"paper"`` (eq. 4) or ``"lagged"`` regressor, with mean,
  variance, analytic mean Jacobian, save/load.
* :mod:`~platoonmpc.gp.symbolic` — the posterior as CasADi expressions (eqs. 5–8).
* :mod:`~platoonmpc.gp.data` — :class:`ResidualDataset` (z, y of eqs. 3–4 from x, u_prev,
  u, x⁺).
* :mod:`~platoonmpc.gp.excitation` — open-loop excitation of a plant over the envelope.
* :mod:`~platoonmpc.gp.train` — :func:`train`, held-out :func:`evaluate`.
* :mod:`~platoonmpc.gp.defaults` — the shipped model, :func:`load_default`, its recipe.
* :mod:`~platoonmpc.gp.files` — the ``.npz`` file envelope and the GP error types.
* :mod:`~platoonmpc.gp.settings` — the collection and training settings, the recipe.

The names below load on first use, so that the light :mod:`~platoonmpc.gp.settings`
(the command line's defaults) does not import the GP.
"""

_EXPORTS = {"SparseGP": "sparse", "OUTPUT_NAMES": "sparse", "GPModelError": "files",
            "GPDataError": "files", "REGRESSORS": "settings"}

__all__ = ["SparseGP", "GPModelError", "GPDataError", "REGRESSORS", "OUTPUT_NAMES"]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib import import_module

    return getattr(import_module(f".{module}", __name__), name)
