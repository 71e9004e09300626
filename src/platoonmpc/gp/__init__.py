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
"""

from .files import GPDataError, GPModelError
from .data import REGRESSORS
from .sparse import OUTPUT_NAMES, SparseGP

__all__ = ["SparseGP", "GPModelError", "GPDataError", "REGRESSORS", "OUTPUT_NAMES"]
