"""The names the package accepts: bundled scenarios and campaign specs, V2V topologies.

Light on purpose (the standard library only): the command line's choices and help text
come from here without importing the simulator, the controller or NumPy; the modules that
use the names (:mod:`platoonmpc.sim.scenario`, :mod:`platoonmpc.platoon.graph`,
:mod:`platoonmpc.campaign.spec`) import them from here.
"""

from __future__ import annotations

from importlib import resources

SCENARIOS = ("single-cruise", "single-speed-change", "single-braking", "plf-speed-change",
             "plf-lane-change", "plf-emergency-braking", "plf-stop-and-go", "acc-speed-change",
             "comm-outage", "lossy-plf", "outage-braking", "spoofed-v2v", "single-stop")
"""The bundled scenarios (``platoonmpc/configs/<name>.json``), in the order of the help."""

SCENARIO_ALIASES = {"single-lap": "single-cruise"}
"""Former scenario names that still work (``single-lap`` drives an open road, not a lap)."""

TOPOLOGIES = ("pf", "plf", "bd", "tpf", "a2a", "custom")
"""Names accepted by :attr:`~platoonmpc.platoon.graph.GraphConfig.topology` (see its
description)."""


def bundled_specs() -> tuple[str, ...]:
    """Names of the bundled campaign specs (``platoonmpc/configs/campaigns``)."""
    folder = resources.files("platoonmpc") / "configs" / "campaigns"
    return tuple(sorted(p.name.rsplit(".", 1)[0] for p in folder.iterdir()
                        if p.name.endswith((".yaml", ".yml", ".json"))))
