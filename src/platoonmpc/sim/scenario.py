"""Scenarios: road, lane, speed profile, plant, duration, platoon (typed and frozen).

A scenario file (``platoonmpc/configs/<name>.json``) holds ``{"scenario": {...},
"controller": {...changes to the default MPCC config...}}``; :func:`load_run_config`
also reads a ``config.json`` written by a run (full resolved config) to replay it.
A scenario without a ``platoon`` entry is one car (the N = 1 case of the same simulator,
:mod:`platoonmpc.sim.simulator`); with one, ``platoon.cars`` cars drive in formation, the
leader on the speed profile, the followers on eq. (2) (Section II-A, IV-A).
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field, field_validator, model_validator

from ..config import Frozen, build, deep_merge
from ..errors import ConfigError, UnknownNameError
from ..names import SCENARIO_ALIASES, SCENARIOS
from ..mpc.settings import MpccConfig, default_config
from ..comm.channel import ChannelConfig
from ..comm.plausibility import PlausibilityConfig
from ..estimation.predecessor import PredecessorConfig
from ..estimation.radar import RadarConfig
from ..estimation.sensors import SensorConfig
from ..platoon.graph import GraphConfig
from ..supervisor.regime import SupervisorConfig
from ..vehicle.params import VehicleParams
from ..vehicle.disturbance import DisturbanceConfig
from ..vehicle.plant_params import ParameterSpread, PlantParams


class SpeedStep(Frozen):
    """From time ``t_s`` [s] on, the target speed is ``v`` [m/s], reached at ``accel`` [m/s²]."""

    t_s: Annotated[float, Field(ge=0)]
    v: Annotated[float, Field(ge=0, le=60)]
    accel: Annotated[float, Field(gt=0, le=15)] = 2.0


class StopAt(Frozen):
    """Stop the reference point at ``s_m`` [m] (decelerating at most ``decel`` [m/s²]),
    hold it ``hold_s`` [s], then drive off to ``v_after`` [m/s] at ``accel_after``."""

    s_m: Annotated[float, Field(ge=0)]
    decel: Annotated[float, Field(gt=0, le=10)] = 3.0
    hold_s: Annotated[float, Field(ge=0, le=600)] = 5.0
    v_after: Annotated[float, Field(ge=0, le=60)] = 15.0
    accel_after: Annotated[float, Field(gt=0, le=10)] = 2.0


class SpeedProfile(Frozen):
    """Reference speed of a virtual point moving along the lane (the leader's exogenous
    profile, Section IV): ``v0`` until the point passes ``s_change`` [m], then a
    constant-rate ramp (``accel`` [m/s²], > 0) to ``v1``; each of ``steps`` (in time
    order) then sets a new target from its time on (stop-and-go)."""

    v0: Annotated[float, Field(ge=0, le=60)]
    v1: Annotated[float, Field(ge=0, le=60)]
    s_change: Annotated[float, Field(ge=0)] = 1e12
    accel: Annotated[float, Field(gt=0, le=15)] = 2.0
    steps: tuple[SpeedStep, ...] = ()
    stop: StopAt | None = None

    @model_validator(mode="after")
    def _ordered(self) -> "SpeedProfile":
        times = [st.t_s for st in self.steps]
        if times != sorted(times):
            raise ValueError(f"steps must be in time order, got t_s = {times}")
        return self

    def speed(self, s_point: float, v_now: float, dt: float, t: float = 0.0,
              stopped_at: float | None = None) -> float:
        """Reference speed [m/s] one step ``dt`` [s] after ``v_now`` at progress
        ``s_point`` [m] and time ``t`` [s] (the speed held over the step from ``t``).

        With ``stop``, ``stopped_at`` is the time [s] the point came to rest at the stop
        (the caller keeps it: see :meth:`at_stop`); None while it has not.
        """
        return self.advance(s_point, v_now, dt, t, stopped_at)[1]

    def preview(self, s_point: float, v_point: float, dt: float, n: int, t: float = 0.0,
                stopped_at: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The virtual point's next ``n`` steps: progress [m] and speed [m/s] at the
        ``n + 1`` nodes ``t, t + dt, …`` (node 0 is the point now), advanced by the same
        rule as the point itself (:meth:`advance`), so node k is where
        the point will be k steps on. The profile is known in advance, so the leader's
        progress reference previews a coming speed change instead of reacting to the
        position error it leaves behind."""
        s, v, stop = float(s_point), float(v_point), stopped_at
        s_out, v_out = [s], [v]
        advance = self.advance
        for k in range(1, n + 1):
            s, v, stop = advance(s, v, dt, t + (k - 1) * dt, stop)
            s_out.append(s)
            v_out.append(v)
        return np.array(s_out, dtype=float), np.array(v_out, dtype=float)

    def advance(self, s_point: float, v_point: float, dt: float, t: float = 0.0,
                stopped_at: float | None = None) -> tuple[float, float, float | None]:
        """The virtual point one step ``dt`` on from time ``t``: ``(s, v, stopped_at)``
        with the speed held over the step (:meth:`speed`), ``s += v dt``, and
        ``stopped_at`` set to ``t + dt`` when the point comes to rest at the stop."""
        st = self.stop
        if st is not None and stopped_at is not None:  # resting at the stop, then off
            if t + 1e-9 < stopped_at + st.hold_s:
                v = 0.0
            else:
                step = st.accel_after * dt
                v = float(min(max(st.v_after, v_point - step), v_point + step))
        else:
            # the profile's target: v0, the ramp past s_change, the latest step begun
            target, accel = (self.v0, None) if s_point < self.s_change else \
                (self.v1, self.accel)
            for later in self.steps:
                if t + 1e-9 >= later.t_s:
                    target, accel = later.v, later.accel
            if accel is None:
                v = self.v0
            else:
                step = accel * dt
                v = float(min(max(target, v_point - step), v_point + step))
            if st is not None:
                # the fastest speed from which the point still stops at s_m at `decel`
                room = max(st.s_m - s_point, 0.0)
                v_stop = max(math.sqrt(2.0 * st.decel * room) - 0.5 * st.decel * dt, 0.0)
                v = min(v, v_stop, room / dt)
        s = s_point + v * dt
        if stopped_at is None and st is not None and self.at_stop(s, v):
            stopped_at = t + dt
        return s, v, stopped_at

    def at_stop(self, s_point: float, v_point: float) -> bool:
        """Whether the point has come to rest at the stop (within 1 cm)."""
        return self.stop is not None and v_point <= 1e-9 and s_point >= self.stop.s_m - 0.01


class LaneChange(Frozen):
    """The upper layer's lane change (Section IV-A.2): at ``t_s`` [s] every car's reference
    path is replaced by one that leaves ``lane`` for ``lane_to`` over ``length_m`` [m],
    starting ``lead_m`` [m] ahead of the leader."""

    t_s: Annotated[float, Field(ge=0)] = 37.0
    lane_to: Annotated[int, Field(ge=0)]
    lead_m: Annotated[float, Field(ge=0, le=1000)] = 20.0
    length_m: Annotated[float, Field(gt=10, le=2000)] = 150.0


class SpoofConfig(Frozen):
    """A faulty sender: from ``t_s`` [s] on it broadcasts its plan ``ahead_m`` [m] ahead."""

    t_s: Annotated[float, Field(ge=0)]
    ahead_m: Annotated[float, Field(ge=-100, le=100)]


class CarSpec(Frozen):
    """One car of a heterogeneous platoon: its nominal model, its plant and its GP file."""

    vehicle: VehicleParams = VehicleParams()
    plant: PlantParams | None = Field(None, description="dual-track plant parameters "
                                      "(default: the bundled car)")
    gp_model: str | None = Field(None, description="GP file of this car's controller "
                                 "(default: controller.gp.model)")
    spoof: SpoofConfig | None = Field(None, description="make this car a faulty V2V sender")


class PlatoonConfig(Frozen):
    """The formation: size, spacing policy, V2V graph and the cars (Sections II-A, IV-A).

    Car 0 is the leader (front); car i starts ``(n − 1 − i) start_gap`` ahead of the
    rearmost car, which starts at the scenario's ``s_start``, all at the profile's ``v0``.
    """

    cars: Annotated[int, Field(ge=1, le=200)] = 5
    d0_m: Annotated[float, Field(gt=0, le=200)] = Field(
        14.0, description="constant-distance gap d0 of eq. (2), CoG to CoG [m]")
    graph: GraphConfig = GraphConfig()
    start_gap_m: Annotated[float, Field(gt=0, le=500)] | None = Field(
        None, description="CoG gap between consecutive cars at the start [m] (default d0)")
    car_specs: tuple[CarSpec, ...] = Field(
        (), description="per-car overrides: empty (all cars the paper's) or one per car")
    tail_speed_std_mps: Annotated[float, Field(ge=0, le=20)] = Field(
        0.5, description="speed std [m/s] a received plan's extension beyond its horizon "
        "grows its progress std by")
    spread: ParameterSpread | None = Field(
        None, description="per-car spread of the dual-track plants (seeded per car)")
    supervisor: SupervisorConfig = SupervisorConfig()
    plausibility: PlausibilityConfig = PlausibilityConfig()
    radar: RadarConfig = RadarConfig()
    predecessor_filter: PredecessorConfig = PredecessorConfig()

    @model_validator(mode="after")
    def _specs(self) -> "PlatoonConfig":
        if self.car_specs and len(self.car_specs) != self.cars:
            raise ValueError(f"car_specs must be empty or have one entry per car "
                             f"({self.cars}), got {len(self.car_specs)}")
        return self

    @property
    def start_gap(self) -> float:
        """CoG gap at the start [m]."""
        return self.d0_m if self.start_gap_m is None else self.start_gap_m

    def car(self, i: int) -> CarSpec:
        """The spec of car ``i`` (the default car without overrides)."""
        return self.car_specs[i] if self.car_specs else CarSpec()


class ScenarioConfig(Frozen):
    """One car on the plant along a bundled road's lane."""

    name: str
    road: str = "gra_a90"
    lane: Annotated[int, Field(ge=0)] = 1
    s_start: Annotated[float, Field(ge=0)] = 5.0
    s_end_margin: Annotated[float, Field(ge=0)] = 40.0
    duration_s: Annotated[float, Field(gt=0, le=3600)] = 200.0
    speed: SpeedProfile
    plant: str = Field("dual_track", description="dual_track, nominal, "
                       "'package.module:Class' or a plugin of the entry-point group "
                       "platoonmpc.plants (platoonmpc.sim.plants)")
    offset_m: float = Field(0.0, description="initial lateral offset from the lane centre [m]")
    seed: int = 0
    platoon: PlatoonConfig | None = Field(None, description="the formation; none = one car")
    v2v: ChannelConfig = Field(ChannelConfig(), description="the V2V channel (default: "
                               "lossless, next step)")
    disturbance: DisturbanceConfig | None = Field(
        None, description="wind, gusts, low-friction patches acting on every dual-track plant")
    sensing: SensorConfig | None = Field(
        default_factory=SensorConfig, description="every car's own sensors (GNSS/INS-like) "
        "and state estimator, feeding its controller (default: RTK-class sensors); null: "
        "ideal sensing, each controller is handed its true state (ablations)")
    lane_change: LaneChange | None = None

    @field_validator("plant")
    @classmethod
    def _plant(cls, name: str) -> str:
        from .plants import check_plant_name

        try:
            return check_plant_name(name)
        except ConfigError as err:  # pydantic reports it under this field
            raise ValueError(str(err).removeprefix("scenario.plant: ")) from None

    @property
    def n_cars(self) -> int:
        """Number of cars (1 without a platoon)."""
        return 1 if self.platoon is None else self.platoon.cars


class RunConfig(Frozen):
    """Everything needed to replay a run exactly."""

    scenario: ScenarioConfig
    controller: MpccConfig

    @model_validator(mode="after")
    def _fits(self) -> "RunConfig":
        sc = self.scenario
        if sc.lane_change is not None and sc.lane_change.lane_to == sc.lane:
            raise ValueError(f"scenario.lane_change.lane_to must differ from scenario.lane "
                             f"({sc.lane})")
        return self


def canonical_scenario(name: str) -> str:
    """The bundled scenario ``name`` stands for (an alias resolved); raises
    :class:`UnknownNameError`."""
    name = SCENARIO_ALIASES.get(name, name)
    if name not in SCENARIOS:
        raise UnknownNameError(f"unknown scenario {name!r}; choose from {list(SCENARIOS)}")
    return name


def scenario_file(name: str) -> Path:
    """Path of a bundled scenario file (aliases accepted); raises :class:`UnknownNameError`."""
    name = canonical_scenario(name)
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
