"""SQP-MPCC of one car: augmented model, stage QP data, controller (Section III)."""

from .controller import Context, MpccController, StepResult
from .settings import MpccConfig, default_config

__all__ = ["MpccController", "Context", "StepResult", "MpccConfig", "default_config"]
