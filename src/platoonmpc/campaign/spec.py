"""A campaign spec: a scenario, the axes to sweep (grid) or sample, and its run list.

A spec file (YAML or JSON)::

    name: smoke
    scenario: lossy-plf            # a bundled scenario, or  config: my-scenario.json
    changes: {scenario: {duration_s: 5}}   # as platoonmpc.run(changes=...), every run
    grid:                          # every combination of these values
      gp: [false, true]
      cars: [2, 3]
    sample:                        # n seeded draws, each combined with every grid point
      n: 4
      seed: 1
      axes:
        loss: {uniform: [0.0, 1.0]}
        burst_s: {choice: [0.0, 0.5]}
        seed: {integers: [0, 1000000]}

The run list is deterministic: the sample points in draw order, each with the grid points
in the order of :func:`itertools.product` over the grid's axes as written. Each axis is
drawn from its own generator, seeded by the sample's seed and the axis name, so adding an
axis leaves the others' draws unchanged. A run is the full resolved
:class:`~platoonmpc.sim.scenario.RunConfig`; its ``config_hash`` is the SHA-256 of its
canonical JSON and its ``run_id`` the hash's first 16 hex digits, so two spec points that
give the same configuration are one run, and resuming goes by content, not position.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import zlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from ..config import Frozen, build
from ..errors import ConfigError
from ..names import bundled_specs
from ..sim.scenario import RunConfig
from .axes import AXES, apply_axes, check_value

__all__ = ["CampaignSpec", "Distribution", "SampleSpec", "PlannedRun", "load_spec",
           "plan_runs", "bundled_specs", "config_hash"]


class Distribution(Frozen):
    """How a sampled axis is drawn: exactly one of

    ``uniform: [lo, hi]``     a float, uniform on [lo, hi];
    ``loguniform: [lo, hi]``  a float whose log is uniform (0 < lo);
    ``integers: [lo, hi]``    an integer, uniform on lo..hi (both included);
    ``choice: [a, b, ...]``   one of the values, each equally likely.
    """

    uniform: tuple[float, float] | None = None
    loguniform: tuple[float, float] | None = None
    integers: tuple[int, int] | None = None
    choice: tuple[Any, ...] | None = Field(None, min_length=1)

    @model_validator(mode="after")
    def _one(self) -> "Distribution":
        given = [k for k in ("uniform", "loguniform", "integers", "choice")
                 if getattr(self, k) is not None]
        if len(given) != 1:
            raise _fail(f"give exactly one of uniform, loguniform, integers, choice "
                             f"(got {given or 'none'})")
        lo_hi = self.uniform or self.loguniform or self.integers
        if lo_hi is not None and not lo_hi[0] <= lo_hi[1]:
            raise _fail(f"{given[0]}: lo must not exceed hi (got {list(lo_hi)})")
        if self.loguniform is not None and not self.loguniform[0] > 0:
            raise _fail(f"loguniform: lo must be > 0 (got {self.loguniform[0]})")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in ("uniform", "loguniform", "integers", "choice")
                    if getattr(self, k) is not None)

    def draw(self, rng: np.random.Generator, n: int) -> list:
        """``n`` values (plain Python numbers or the choice's values)."""
        if self.uniform is not None:
            return [float(v) for v in rng.uniform(*self.uniform, n)]
        if self.loguniform is not None:
            lo, hi = (math.log(v) for v in self.loguniform)
            return [float(math.exp(v)) for v in rng.uniform(lo, hi, n)]
        if self.integers is not None:
            return [int(v) for v in rng.integers(self.integers[0], self.integers[1],
                                                 n, endpoint=True)]
        return [self.choice[int(i)] for i in rng.integers(0, len(self.choice), n)]


def _check_axis_values(axis: str, values, where: str) -> tuple:
    try:
        return tuple(check_value(axis, v, f"{where}[{i}]") for i, v in enumerate(values))
    except ValueError as err:
        raise _fail(str(err)) from None


def _fail(message: str) -> PydanticCustomError:
    """A validation error whose message is ``message`` as is (no "Value error, ")."""
    return PydanticCustomError("campaign_spec", message)


def _unknown(axis: str) -> PydanticCustomError:
    return _fail(f"unknown axis {axis!r}; allowed axes: {', '.join(AXES)}")


class SampleSpec(Frozen):
    """``n`` random points, drawn with ``seed``, of the ``axes`` (axis → distribution)."""

    n: Annotated[int, Field(ge=1, le=1_000_000)]
    seed: Annotated[int, Field(ge=0)] = 0
    axes: dict[str, Distribution] = Field(min_length=1)

    @field_validator("axes")
    @classmethod
    def _axes(cls, axes: dict[str, Distribution]) -> dict[str, Distribution]:
        for name, dist in axes.items():
            if name not in AXES:
                raise _unknown(name)
            column, where = AXES[name].column, f"{name}.{dist.kind}"
            if dist.kind in ("uniform", "loguniform") and column != "float64":
                raise _fail(f"{where}: axis {name!r} takes {column} values; use "
                            "choice" + (" or integers" if column == "int64" else ""))
            if dist.kind == "integers" and column not in ("int64", "float64"):
                raise _fail(f"{where}: axis {name!r} takes {column} values; use choice")
            values = dist.choice if dist.kind == "choice" else getattr(dist, dist.kind)
            checked = _check_axis_values(name, values, where)
            if dist.kind == "choice":
                axes[name] = dist.model_copy(update={"choice": checked})
        return axes


class CampaignSpec(Frozen):
    """A campaign: the scenario, the changes every run shares, the grid and the sample."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
    description: str = ""
    scenario: str | None = Field(None, description="a bundled scenario name")
    config: str | None = Field(None, description="a scenario file (relative to the spec)")
    changes: dict[str, dict] = Field(default_factory=dict, description="changes of every "
                                     "run: {scenario: {...}, controller: {...}}")
    grid: dict[str, tuple[Any, ...]] = Field(default_factory=dict)
    sample: SampleSpec | None = None

    @field_validator("changes")
    @classmethod
    def _changes(cls, changes: dict) -> dict:
        unknown = sorted(set(changes) - {"scenario", "controller"})
        if unknown:
            raise _fail(f"unknown keys {unknown}; allowed: scenario, controller")
        return changes

    @field_validator("grid")
    @classmethod
    def _grid(cls, grid: dict[str, tuple]) -> dict[str, tuple]:
        for name, values in grid.items():
            if name not in AXES:
                raise _unknown(name)
            if not values:
                raise _fail(f"{name}: give at least one value")
            grid[name] = _check_axis_values(name, values, name)
        return grid

    @model_validator(mode="after")
    def _whole(self) -> "CampaignSpec":
        if (self.scenario is None) == (self.config is None):
            raise _fail("give exactly one of scenario (a bundled name) and config "
                             "(a scenario file)")
        both = sorted(set(self.grid) & set(self.sample.axes if self.sample else ()))
        if both:
            raise _fail(f"axes {both} are both in grid and in sample.axes; give each "
                             "axis once")
        return self

    @property
    def axes(self) -> tuple[str, ...]:
        """The spec's axes, in :data:`~platoonmpc.campaign.axes.AXES` order."""
        mine = set(self.grid) | set(self.sample.axes if self.sample else ())
        return tuple(a for a in AXES if a in mine)

    def points(self) -> list[dict[str, Any]]:
        """Every run's axis values, in run order (before removing duplicate runs)."""
        names = list(self.grid)
        grid = [dict(zip(names, combo)) for combo in itertools.product(*self.grid.values())]
        if self.sample is None:
            return grid
        draws = {a: d.draw(_axis_rng(self.sample.seed, a), self.sample.n)
                 for a, d in self.sample.axes.items()}
        return [dict({a: v[i] for a, v in draws.items()}, **g)
                for i in range(self.sample.n) for g in grid]


def _axis_rng(seed: int, axis: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(axis.encode())])


@dataclass(frozen=True)
class PlannedRun:
    """One run of a campaign: its axis values, its configuration and its identity."""

    values: dict[str, Any]
    config: RunConfig
    config_hash: str

    @property
    def run_id(self) -> str:
        return self.config_hash[:16]


def config_hash(cfg: RunConfig) -> str:
    """SHA-256 (hex) of the configuration's canonical JSON (sorted keys, no spaces)."""
    text = json.dumps(cfg.model_dump(mode="json"), sort_keys=True, separators=(",", ":"),
                      allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def plan_runs(spec: CampaignSpec) -> list[PlannedRun]:
    """The campaign's runs, in run order, each configuration once.

    Raises
    ------
    ConfigError
        A point is not a valid run (naming the point's axis values and the field).
    """
    runs, seen = [], set()
    for i, values in enumerate(spec.points()):
        try:
            cfg = apply_axes(spec.scenario, spec.config, spec.changes or None, values)
        except ConfigError as err:
            raise ConfigError(f"campaign {spec.name!r}, run {i} {values}: {err}") from None
        h = config_hash(cfg)
        if h not in seen:
            seen.add(h)
            runs.append(PlannedRun(values, cfg, h))
    return runs


# ---------------------------------------------------------------------- spec files
def _spec_path(spec: str) -> Path:
    path = Path(spec)
    if path.is_file():
        return path
    if spec in bundled_specs():
        folder = resources.files("platoonmpc") / "configs" / "campaigns"
        for suffix in (".yaml", ".yml", ".json"):
            candidate = Path(str(folder / f"{spec}{suffix}"))
            if candidate.is_file():
                return candidate
    raise ConfigError(f"campaign spec {spec!r}: no such file, nor a bundled spec "
                      f"({', '.join(bundled_specs())})")


def load_spec(spec: str | Path) -> CampaignSpec:
    """Read a campaign spec: a bundled name or a YAML/JSON file.

    A ``config`` path in the file is taken relative to the file's folder.

    Raises
    ------
    ConfigError
        Unreadable file, or a field out of range (naming it: ``CampaignSpec.grid: ...``).
    """
    path = _spec_path(str(spec))
    text = path.read_text()
    if path.suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ConfigError(f"{path}: not valid JSON (line {err.lineno}: {err.msg})") \
                from None
    else:
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f" (line {mark.line + 1})" if mark is not None else ""
            raise ConfigError(f"{path}: not valid YAML{where}: "
                              f"{getattr(err, 'problem', err)}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping with name, scenario, grid, sample")
    try:
        parsed = build(CampaignSpec, data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    if parsed.config is not None:
        parsed = parsed.model_copy(update={"config": str(path.parent / parsed.config)})
    return parsed
