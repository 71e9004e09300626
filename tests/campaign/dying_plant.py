"""A plant whose first construction kills its process (a worker dying mid-run).

Test-only: ``DYING_PLANT_MARKER`` names a file; the first plant built where it does not
exist creates it and ends the process at once (``os._exit``, no clean-up, as a crash or
the OOM killer would); every later plant is the bundled dual-track car.
"""

import os
from pathlib import Path

from platoonmpc.vehicle import DualTrackPlant


def DyingPlant(seed=None):
    marker = Path(os.environ["DYING_PLANT_MARKER"])
    if not marker.exists():
        marker.write_text(str(os.getpid()))
        os._exit(3)
    return DualTrackPlant(seed=seed)
