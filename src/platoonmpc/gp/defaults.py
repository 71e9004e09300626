"""The GP model shipped with the package and the recipe that makes it.

A new user never trains by hand: :func:`load_default` reads ``gp/data/default_gp.npz``,
a model of the bundled :class:`~platoonmpc.vehicle.DualTrackPlant` (default
:class:`~platoonmpc.vehicle.PlantParams`, no noise) relative to
``NominalModel(PAPER_CAR, Ts=0.1)``. It is made by exactly

    platoonmpc gp collect --seed 0 --out data.npz
    platoonmpc gp train data.npz --out default_gp.npz        # regressor "lagged"

i.e. :func:`build_default` with :data:`RECIPE_SEED`, :data:`RECIPE_EXCITATION` and
:data:`RECIPE_TRAIN` (the CLI defaults, kept in the light :mod:`~platoonmpc.gp.settings`);
``tests/gp/test_defaults.py`` re-runs it and compares the result with the shipped file
(the dataset by its SHA-256 and the posterior on every run; the whole fit, about a
minute, under ``pytest -m slow``).

The fit reproduces to the last bits only on the same BLAS kernels: the hyper-parameter
optimisation amplifies the round-off of OpenBLAS's CPU-specific kernels (OpenBLAS picks
them at load time: ``threadpoolctl.threadpool_info()``'s ``architecture``). The shipped
file was made with the ``SkylakeX`` kernels (:data:`RECIPE_BLAS_CORETYPE`); on a CPU whose
default is another (an AMD EPYC picks ``Haswell``) the same recipe gives a model whose
length-scales differ by ≈ 1 % and whose mean differs by up to ≈ 0.7 σ of the shipped
model's posterior, on a bit-identical dataset. ``OPENBLAS_CORETYPE=SkylakeX`` (set before
NumPy is imported; the CPU needs AVX-512) selects the shipped file's kernels.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from ..vehicle import PAPER_CAR, NominalModel
from .data import ResidualDataset, nominal_fingerprint
from .excitation import collect
from .settings import RECIPE_EXCITATION, RECIPE_SEED, RECIPE_TRAIN, ExcitationConfig, \
    TrainConfig
from .sparse import SparseGP
from .train import train

DEFAULT_TS = 0.1  # s, the paper's T_s,MPC
RECIPE_BLAS_CORETYPE = "SkylakeX"
"""OpenBLAS kernels (``OPENBLAS_CORETYPE``) of the run that made the shipped file."""


def default_nominal() -> NominalModel:
    """The nominal model the shipped GP's residuals are relative to."""
    return NominalModel(PAPER_CAR, Ts=DEFAULT_TS)


def default_model_path() -> Path:
    """Path of the shipped model file inside the installed package."""
    return Path(str(resources.files("platoonmpc.gp") / "data" / "default_gp.npz"))


def collect_default(seed: int = RECIPE_SEED,
                    excitation: ExcitationConfig = RECIPE_EXCITATION) -> ResidualDataset:
    """Excitation data of the bundled plant (default parameters) for the default nominal."""
    # the recipe drives the "real" car; the rest of gp/ (and mpc/) never imports it
    from ..vehicle.plant import DualTrackPlant
    from ..vehicle.plant_params import PlantParams

    params = PlantParams()
    meta = {"plant": {"class": "DualTrackPlant", "params": params.model_dump(),
                      "noise": "none"}}
    return collect(lambda s: DualTrackPlant(params, seed=s), default_nominal(), excitation,
                   seed=seed, metadata=meta)


def build_default(seed: int = RECIPE_SEED, excitation: ExcitationConfig = RECIPE_EXCITATION,
                  config: TrainConfig = RECIPE_TRAIN) -> SparseGP:
    """Re-make the shipped model from scratch (collect, then train)."""
    return train(collect_default(seed, excitation), config)


def load_default(model: NominalModel | None = None) -> SparseGP:
    """The shipped GP; with ``model``, check it was trained for that nominal model.

    Raises
    ------
    GPModelError
        If the file is missing/corrupt or ``model`` differs from the one it was made for.
    """
    expect = None if model is None else nominal_fingerprint(model)
    return SparseGP.load(default_model_path(), expect=expect)
