"""Settings of GP data collection and training, the shipped model's recipe, the regressors.

Light on purpose (pydantic, no NumPy): the command line's ``gp`` defaults come from here
(:data:`RECIPE_SEED`, :data:`RECIPE_EXCITATION`, :data:`RECIPE_TRAIN`) without importing
the plant or the GP; :mod:`~platoonmpc.gp.excitation`, :mod:`~platoonmpc.gp.train`,
:mod:`~platoonmpc.gp.data` and :mod:`~platoonmpc.gp.defaults` import them from here.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ..config import Frozen

REGRESSORS = {"paper": ("vx", "vy", "omega", "D", "delta"),
              "lagged": ("vx", "vy", "omega", "D", "delta", "D_prev", "delta_prev")}
"""Input names of each GP regressor kind (eq. 4 and its lagged extension)."""


class ExcitationConfig(Frozen):
    """Settings of :func:`~platoonmpc.gp.excitation.collect` (SI units)."""

    duration_s: float = Field(1500.0, gt=0, le=1e6, description="total driving time [s]")
    episode_s: float = Field(60.0, gt=0, le=3600, description="longest episode [s]")
    segment_s: tuple[float, float] = Field((1.0, 5.0), description="segment length range [s]")
    v_min: float = Field(5.0, gt=0, le=60, description="lowest speed of the envelope [m/s]")
    v_max: float = Field(35.0, gt=0, le=80, description="highest speed [m/s]")
    v_abort: float = Field(3.0, gt=0, le=60, description="episode ends below this v_x [m/s]")
    mu: float = Field(1.0, gt=0.05, le=2.0, description="road friction used to size steering")
    usage_max: float = Field(1.1, gt=0, le=3, description="largest δ / δ_lim(v) [-]")
    rate_min: float = Field(0.05, gt=0, le=1, description="slowest command rate / nominal limit")
    slip_abort: float = Field(0.15, gt=0, le=1, description="episode ends if |v_y| > this v_x")
    p_pulse: float = Field(0.35, ge=0, le=1, description="probability of a D-pulse segment")
    k_speed: float = Field(0.25, gt=0, le=5, description="speed P-gain [1/(m/s)]")

    @model_validator(mode="after")
    def _check(self) -> "ExcitationConfig":
        if not (0 < self.segment_s[0] <= self.segment_s[1]):
            raise ValueError(f"segment_s must be an increasing positive pair, got {self.segment_s}")
        if not (self.v_abort < self.v_min < self.v_max):
            raise ValueError(f"need v_abort < v_min < v_max, got {self.v_abort}, "
                             f"{self.v_min}, {self.v_max}")
        return self


class TrainConfig(Frozen):
    """Settings of :func:`~platoonmpc.gp.train.train` (constructor arguments of
    :class:`~platoonmpc.gp.sparse.SparseGP`)."""

    n_inducing: int = Field(100, ge=1, le=100, description="inducing points M")
    method: Literal["fitc", "dtc"] = "fitc"
    n_hyper: int = Field(400, ge=10, le=5000, description="marginal-likelihood subset size")
    n_restarts: int = Field(0, ge=0, le=20)
    n_iter: int = Field(100, ge=0, le=1000,
                        description="L-BFGS-B iterations of each output's sparse evidence")
    inducing_iter: int = Field(50, ge=0, le=1000,
                               description="joint iterations also moving the inducing points")
    random_state: int = Field(0, ge=0)
    regressor: Literal["paper", "lagged"] = Field(
        "lagged", description="GP input: eq. (4)'s z, or z plus the previous command")


# the recipe of the shipped model (platoonmpc.gp.defaults) and the CLI's defaults
RECIPE_SEED = 0
RECIPE_EXCITATION = ExcitationConfig()
RECIPE_TRAIN = TrainConfig()
