"""The axes a campaign sweeps or samples, and the configuration each one sets.

Every axis has a value type with its allowed range (checked when the spec is read, the
error naming the axis) and a rule that applies a value to a resolved
:class:`~platoonmpc.sim.scenario.RunConfig`. The rules are applied in the order of
:data:`AXES` (the platoon's size first: the outages and the spread depend on it), each
to the configuration the previous ones left, so a run is a full, validated RunConfig.
``docs/campaign.md`` holds the same table for readers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Callable, Literal

from pydantic import Field, TypeAdapter, ValidationError

from ..platoon.graph import TOPOLOGIES
from ..sim.scenario import RunConfig

__all__ = ["AXES", "Axis", "apply_axes", "check_value"]

_FOREVER_S = 1e6  # an outage "to the end of the run": past any duration (≤ 3600 s)


@dataclass(frozen=True)
class Axis:
    """One campaign axis: its value type (with range), its table column type, what it sets."""

    name: str
    value_type: Any
    column: str  # "int64", "float64", "bool", "string"
    sets: str    # the configuration it changes, for the docs and error messages

    @property
    def adapter(self) -> TypeAdapter:
        return _adapter(self.name)


def _fin(lo: float, hi: float, *, gt: bool = False) -> Any:
    bound = {"gt": lo} if gt else {"ge": lo}
    return Annotated[float, Field(le=hi, allow_inf_nan=False, **bound)]


_TOPOLOGY = Literal[tuple(t for t in TOPOLOGIES if t != "custom")]  # type: ignore[valid-type]

AXES: dict[str, Axis] = {a.name: a for a in (
    Axis("cars", Annotated[int, Field(ge=1, le=200)], "int64", "scenario.platoon.cars"),
    Axis("topology", _TOPOLOGY, "string", "scenario.platoon.graph.topology"),
    Axis("duration_s", _fin(0, 3600, gt=True), "float64", "scenario.duration_s"),
    Axis("seed", Annotated[int, Field(ge=0, le=2**63 - 1)], "int64", "scenario.seed"),
    Axis("gp", bool, "bool", "controller.gp.enabled"),
    Axis("loss", _fin(0, 1), "float64",
         "scenario.v2v.loss: mean loss rate (bernoulli p, or the Gilbert-Elliott chain's "
         "stationary loss with burst_s)"),
    Axis("burst_s", _fin(0, 3600), "float64",
         "scenario.v2v.loss: mean burst length [s] (Gilbert-Elliott mean_bad_s, "
         "p_bad = 1, p_good = 0); 0: independent losses"),
    Axis("latency_s", _fin(0, 10), "float64", "scenario.v2v.latency.mean_ms (x 1000)"),
    Axis("jitter_s", _fin(0, 10), "float64", "scenario.v2v.latency.jitter_ms (x 1000)"),
    Axis("outage_start_s", _fin(0, 3600) | None, "float64",
         "scenario.v2v.outages: every car's links from this time on (null: no outage)"),
    Axis("outage_duration_s", _fin(0, 3600, gt=True), "float64",
         "scenario.v2v.outages: their length [s] (default: to the end of the run)"),
    Axis("mass_spread", _fin(0, 0.5), "float64", "scenario.platoon.spread.mass"),
    Axis("tyre_spread", _fin(0, 0.5), "float64", "scenario.platoon.spread.cornering"),
    Axis("mu", _fin(0.05, 2), "float64",
         "scenario.disturbance.road_patches: the whole road, every lane, at this "
         "friction factor (the plants'; the controller's limit is controller_mu)"),
    Axis("controller_mu", _fin(0, 2, gt=True), "float64", "controller.limits.mu"),
    Axis("radar_noise", _fin(0, 100), "float64",
         "scenario.platoon.radar.sigma_range_m, sigma_range_rate_mps, sigma_azimuth_deg: "
         "the scenario's values times this factor"),
)}

_ADAPTERS: dict[str, TypeAdapter] = {}


def _adapter(name: str) -> TypeAdapter:
    if name not in _ADAPTERS:
        _ADAPTERS[name] = TypeAdapter(AXES[name].value_type)
    return _ADAPTERS[name]


def check_value(axis: str, value: Any, where: str) -> Any:
    """``value`` validated for ``axis`` (coerced to its type); ValueError naming ``where``."""
    if axis not in AXES:
        raise ValueError(f"{where}: unknown axis {axis!r}; allowed axes: {', '.join(AXES)}")
    if AXES[axis].column in ("int64", "float64") and isinstance(value, bool):
        raise ValueError(f"{where}: expected a number, got {value!r}")
    try:
        return AXES[axis].adapter.validate_python(value, strict=AXES[axis].column == "bool")
    except ValidationError as err:
        msg = "; ".join(e["msg"] for e in err.errors())
        raise ValueError(f"{where}: {msg} (got {value!r})") from None


# ---------------------------------------------------------------------- applying values
def apply_axes(scenario: str | None, config: str | None, changes: dict | None,
               values: dict[str, Any]) -> RunConfig:
    """The run of ``scenario`` (a bundled name) or ``config`` (a scenario file), with
    ``changes`` (as :func:`platoonmpc.api.resolve_run`'s) and every axis value of
    ``values`` applied in :data:`AXES` order.

    Raises
    ------
    ConfigError
        The combination is not a valid run (naming the configuration field).
    """
    from ..api import resolve_run

    first = {k: values[k] for k in ("cars", "topology", "duration_s", "seed", "gp")
             if k in values}
    run = resolve_run(scenario, config=config, changes=changes, **first)
    more: dict[str, dict] = {"scenario": {}, "controller": {}}
    for name in AXES:
        if name in values and name in _RULES:
            _RULES[name](run, values, more)
    if more["scenario"] or more["controller"]:
        run = run.replace(**{k: v for k, v in more.items() if v})
    return run


def _loss(run, values, changes) -> None:
    loss = values.get("loss", run.scenario.v2v.loss.mean_loss)
    burst = values.get("burst_s", 0.0)
    if loss == 0.0:
        model = {"model": "none"}
    elif burst == 0.0 or loss == 1.0:
        model = {"model": "bernoulli", "p": loss}
    else:  # a good/bad chain that loses everything in the bad state, π_bad = loss
        good = min(burst * (1.0 - loss) / loss, _FOREVER_S)
        model = {"model": "gilbert_elliott", "p_good": 0.0, "p_bad": 1.0,
                 "mean_good_s": good, "mean_bad_s": burst}
    changes["scenario"].setdefault("v2v", {})["loss"] = {
        "model": None, "p": None, "p_good": None, "p_bad": None, "mean_good_s": None,
        "mean_bad_s": None, **model}


def _loss_from_burst(run, values, changes) -> None:
    if "loss" not in values:
        _loss(run, values, changes)


def _latency(field: str, axis: str) -> Callable:
    def rule(run, values, changes) -> None:
        changes["scenario"].setdefault("v2v", {}).setdefault("latency", {})[field] = \
            1000.0 * values[axis]
    return rule


def _outages(run, values, changes) -> None:
    start = values.get("outage_start_s")
    if start is None:
        outages = [] if "outage_start_s" in values else None
    else:
        end = start + values.get("outage_duration_s", _FOREVER_S)
        outages = [{"t_start_s": start, "t_end_s": end, "car": i}
                   for i in range(run.scenario.n_cars)]
    if outages is None:  # a duration alone: the scenario's outages, their length changed
        dur = values["outage_duration_s"]
        outages = [dict(o.model_dump(), t_end_s=o.t_start_s + dur)
                   for o in run.scenario.v2v.outages]
    changes["scenario"].setdefault("v2v", {})["outages"] = outages


def _duration_only(run, values, changes) -> None:
    if "outage_start_s" not in values:
        _outages(run, values, changes)


def _spread(field: str, axis: str) -> Callable:
    def rule(run, values, changes) -> None:
        pl = _platoon(run, axis)
        if "spread" not in changes["scenario"].setdefault("platoon", {}):
            now = pl.spread.model_dump() if pl.spread is not None else {
                "mass": 0.0, "cornering": 0.0, "friction": 0.0, "drag": 0.0, "brake": 0.0}
            changes["scenario"]["platoon"]["spread"] = now
        changes["scenario"]["platoon"]["spread"][field] = values[axis]
    return rule


def _mu(run, values, changes) -> None:
    from ..road.files import load_road

    road = load_road(run.scenario.road)
    patch = {"s_from_m": 0.0, "s_to_m": float(road.centerline.length),
             "lanes": list(range(road.lanes)), "mu": values["mu"]}
    dist = run.scenario.disturbance
    now = dist.model_dump()["road_patches"] if dist is not None else []
    changes["scenario"]["disturbance"] = {"road_patches": now + [patch]}


def _controller_mu(run, values, changes) -> None:
    changes["controller"]["limits"] = {"mu": values["controller_mu"]}


def _radar(run, values, changes) -> None:
    radar = _platoon(run, "radar_noise").radar
    k = values["radar_noise"]
    changes["scenario"].setdefault("platoon", {})["radar"] = {
        f: k * getattr(radar, f) for f in ("sigma_range_m", "sigma_range_rate_mps",
                                           "sigma_azimuth_deg")}


def _platoon(run, axis: str):
    from ..errors import ConfigError

    if run.scenario.platoon is None:
        raise ConfigError(f"axis {axis}: scenario {run.scenario.name!r} is one car (no "
                          "platoon); give the axis cars ≥ 2 or a platoon scenario")
    return run.scenario.platoon


_RULES: dict[str, Callable] = {
    "loss": _loss, "burst_s": _loss_from_burst,
    "latency_s": _latency("mean_ms", "latency_s"),
    "jitter_s": _latency("jitter_ms", "jitter_s"),
    "outage_start_s": _outages, "outage_duration_s": _duration_only,
    "mass_spread": _spread("mass", "mass_spread"),
    "tyre_spread": _spread("cornering", "tyre_spread"),
    "mu": _mu, "controller_mu": _controller_mu, "radar_noise": _radar,
}
