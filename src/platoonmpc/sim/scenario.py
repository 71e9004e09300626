"""Single-car scenarios: road, lane, speed profile, plant, duration (typed and frozen).

A scenario file (``platoonmpc/configs/<name>.json``) holds ``{"scenario": {...},
"controller": {...changes to the default MPCC config...}}``; :func:`load_run_config`
also reads a ``config.json`` written by a run (full resolved config) to replay it.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from ..config import Frozen, build, deep_merge
from ..errors import ConfigError, UnknownNameError
from ..mpc.settings import MpccConfig, default_config

SCENARIOS = ("single-lap", "single-speed-change", "single-braking")


class SpeedProfile(Frozen):
    """Reference speed of a virtual point moving along the lane: ``v0`` until the point
    passes ``s_change`` [m], then a constant-rate ramp (``accel`` [m/s²], > 0) to ``v1``."""

    v0: Annotated[float, Field(ge=0, le=60)]
    v1: Annotated[float, Field(ge=0, le=60)]
    s_change: Annotated[float, Field(ge=0)] = 1e12
    accel: Annotated[float, Field(gt=0, le=15)] = 2.0

    def speed(self, s_point: float, v_now: float, dt: float) -> float:
        """Reference speed [m/s] one step ``dt`` [s] after ``v_now`` at progress ``s_point``."""
        if s_point < self.s_change:
            return self.v0
        step = self.accel * dt
        return float(np.clip(self.v1, v_now - step, v_now + step))


class ScenarioConfig(Frozen):
    """One car on the plant along a bundled road's lane."""

    name: str
    road: str = "gra_a90"
    lane: Annotated[int, Field(ge=0)] = 1
    s_start: Annotated[float, Field(ge=0)] = 5.0
    s_end_margin: Annotated[float, Field(ge=0)] = 40.0
    duration_s: Annotated[float, Field(gt=0, le=3600)] = 200.0
    speed: SpeedProfile
    plant: Literal["dual_track", "nominal"] = "dual_track"
    offset_m: float = Field(0.0, description="initial lateral offset from the lane centre [m]")
    seed: int = 0


class RunConfig(Frozen):
    """Everything needed to replay a run exactly."""

    scenario: ScenarioConfig
    controller: MpccConfig


def scenario_file(name: str) -> Path:
    """Path of a bundled scenario file; raises :class:`UnknownNameError`."""
    if name not in SCENARIOS:
        raise UnknownNameError(f"unknown scenario {name!r}; choose from {list(SCENARIOS)}")
    return Path(str(resources.files("platoonmpc") / "configs" / f"{name}.json"))


def load_run_config(path: str | Path) -> RunConfig:
    """Read a scenario file (controller *changes*) or a run's ``config.json`` (full)."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path}: not valid JSON (line {err.lineno}: {err.msg})") from None
    run = data.get("run", data)
    if not isinstance(run, dict) or "scenario" not in run:
        raise ConfigError(f"{path}: expected a 'scenario' entry")
    base = default_config().model_dump()
    deep_merge(base, run.get("controller", {}))
    return build(RunConfig, {"scenario": run["scenario"], "controller": base})
