"""GP residual model of the GP-augmented predictor (paper eqs. 3–8).

* :mod:`~platoonmpc.gp.sparse` — :class:`SparseGP`: sparse GP (FITC/DTC, SE-ARD kernel,
  inducing points) with mean, variance, analytic mean Jacobian, CasADi mean expression,
  save/load.
* :mod:`~platoonmpc.gp.data` — :class:`ResidualDataset` (z, y of eqs. 3–4 from x, u, x⁺).
* :mod:`~platoonmpc.gp.excitation` — open-loop excitation of a plant over the envelope.
* :mod:`~platoonmpc.gp.train` — :func:`train`, held-out :func:`evaluate`.
* :mod:`~platoonmpc.gp.defaults` — the shipped model, :func:`load_default`, its recipe.
* :mod:`~platoonmpc.gp.files` — the ``.npz`` file envelope and the GP error types.
"""

from .files import GPDataError, GPModelError
from .sparse import INPUT_NAMES, OUTPUT_NAMES, SparseGP

__all__ = ["SparseGP", "GPModelError", "GPDataError", "INPUT_NAMES", "OUTPUT_NAMES"]
