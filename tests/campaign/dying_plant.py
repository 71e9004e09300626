"""A plant that kills its process once (a worker dying mid-run).

Test-only. ``DYING_PLANT_MARKER`` names a file and ``DYING_PLANT_AT`` a count: the
plant built as the ``DYING_PLANT_AT``-th of this test (counted in ``<marker>.count``)
creates the marker and ends its process at once (``os._exit``, no clean-up, as a crash
or the OOM killer would); every other plant is the bundled dual-track car.
"""

import os
from pathlib import Path

from platoonmpc.vehicle import DualTrackPlant


def DyingPlant(seed=None):
    marker = Path(os.environ["DYING_PLANT_MARKER"])
    counter = marker.with_name(marker.name + ".count")
    with open(counter, "a") as fh:
        fh.write(".")
    if not marker.exists() and counter.stat().st_size >= int(os.environ["DYING_PLANT_AT"]):
        marker.write_text(str(os.getpid()))
        os._exit(3)
    return DualTrackPlant(seed=seed)
