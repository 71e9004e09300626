"""The car: parameters, the controller's nominal model (eq. 1) and the plant."""

from .nominal import INPUT_NAMES, NU, NX, STATE_NAMES, NominalModel
from .params import PAPER_CAR, VehicleParams
from .plant import INTERNAL_NAMES, DualTrackPlant, NominalPlant, Plant
from .plant_params import PlantNoise, PlantParams, TireParams

__all__ = [
    "NominalModel", "VehicleParams", "PAPER_CAR", "NX", "NU", "STATE_NAMES", "INPUT_NAMES",
    "Plant", "DualTrackPlant", "NominalPlant", "PlantParams", "PlantNoise", "TireParams",
    "INTERNAL_NAMES",
]
