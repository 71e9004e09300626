"""The runs the report needs: the paper's scenarios and the ablations' variants.

:func:`plan` lists them as :class:`RunSpec` (a bundled scenario and the overrides of
:func:`platoonmpc.api.resolve_run`); :func:`obtain` runs each one, or reads it from a
folder of earlier run folders when one holds exactly that configuration (matched on the
whole resolved configuration, not on the folder's name).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..errors import ConfigError

__all__ = ["RunSpec", "plan", "obtain", "Obtained", "config_hash", "bodies_of"]

QUICK_CARS = 3
"""Platoon size of a ``--quick`` report."""
NMPC_CARS = 2
"""The RTI vs full-NMPC ablation: a short two-car run (the NMPC takes ≈ 20 ms a step)."""


@dataclass(frozen=True)
class RunSpec:
    """One run of the report.

    Attributes
    ----------
    key : str
        Its name in the report and its folder under ``runs/``.
    scenario : str
        A bundled scenario.
    what : str
        One line for the page.
    options : dict
        Keyword arguments of :func:`platoonmpc.api.resolve_run` (``gp``, ``cars``,
        ``topology``, ``duration_s``, ``controller``, ``changes``).
    """

    key: str
    scenario: str
    what: str
    options: dict = field(default_factory=dict)

    def resolve(self):
        from ..api import resolve_run

        return resolve_run(self.scenario, **self.options)


def plan(quick: bool = False) -> list[RunSpec]:
    """The report's runs. Quick: :data:`QUICK_CARS` cars, shorter runs, the GP ablation on
    Fig. 2 (and its undisturbed twin) only, a 6 s NMPC comparison."""
    cars = {"cars": QUICK_CARS} if quick else {}
    dur = (lambda full, short: {"duration_s": short}) if quick else (lambda full, short: {})
    no_lc = {"changes": {"scenario": {"lane_change": None}}}
    held = {"changes": {"scenario": {"speed": {"v0": 22.0, "v1": 22.0, "steps": []}}}}
    base = [
        RunSpec("plf-speed-change", "plf-speed-change", "Fig. 2: PLF, leader 22 → 15 m/s",
                {**cars, **dur(60, 30)}),
        RunSpec("plf-speed-change-none", "plf-speed-change",
                "Fig. 2's run without the speed change (the same seeds: the road and each "
                "car's sensor noise alone; sim.string_stability.undisturbed)",
                {**cars, **dur(60, 30), **held}),
        RunSpec("plf-lane-change", "plf-lane-change", "Fig. 3: PLF, lane change at 37 s",
                {**cars, **dur(60, 55)}),
        RunSpec("plf-lane-change-none", "plf-lane-change",
                "Fig. 3's run without the lane change (the road geometry alone)",
                {**cars, **dur(60, 55), **no_lc}),
        RunSpec("plf-emergency-braking", "plf-emergency-braking",
                "Fig. 4: PLF, braking 30 → 6 m/s in the curve", {**cars, **dur(30, 25)}),
        RunSpec("acc-speed-change", "acc-speed-change",
                "Fig. 5: ACC (radar + KF), leader 22 → 15 m/s", {**cars, **dur(60, 30)}),
    ]
    gp_on = base[:2] if quick else base
    specs = base + [RunSpec(s.key + "-gp", s.scenario, s.what + ", GP on",
                            {**s.options, "gp": True}) for s in gp_on]
    specs += [RunSpec(f"plf-speed-change-{t}", "plf-speed-change",
                      f"Fig. 2's run on the {t.upper()} graph", {**base[0].options,
                                                                  "topology": t})
              for t in ("pf", "bd")]
    short = {"cars": NMPC_CARS, "duration_s": 6.0 if quick else 16.0}
    specs += [RunSpec(f"speed-change-2cars-{k}", "plf-speed-change",
                      f"{NMPC_CARS} cars, leader 22 → 15 m/s, {k.upper()}",
                      {**short, "controller": k}) for k in ("rti", "nmpc")]
    return specs


def config_hash(cfg) -> str:
    """SHA-256 of a run configuration's canonical JSON."""
    text = json.dumps(cfg.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def bodies_of(cfg) -> list[tuple[float, float]]:
    """(length, width) [m] of every car of a run configuration."""
    pl = cfg.scenario.platoon
    if pl is None:
        from ..vehicle.params import PAPER_CAR

        return [(PAPER_CAR.length_m, PAPER_CAR.width_m)]
    return [(pl.car(i).vehicle.length_m, pl.car(i).vehicle.width_m) for i in range(pl.cars)]


@dataclass
class Obtained:
    """A run of the report: its spec, the :class:`~platoonmpc.api.Run`, where it came from
    (``"run"`` or the folder it was read from) and its wall time [s] (0 when read)."""

    spec: RunSpec
    run: object
    source: str
    wall_s: float
    config_sha256: str


def _index(folder: Path) -> dict[str, Path]:
    """Config hash → run folder, over the run folders directly inside ``folder``."""
    from ..config import build
    from ..mpc.settings import MpccConfig  # noqa: F401  (RunConfig's field types)
    from ..sim.scenario import RunConfig

    found: dict[str, Path] = {}
    for sub in sorted(p for p in folder.iterdir() if p.is_dir()):
        try:
            meta = json.loads((sub / "config.json").read_text())
            cfg = build(RunConfig, meta["run"])
        except (OSError, ValueError, KeyError, TypeError):
            continue  # not a run folder (or another version's): not a candidate
        if meta.get("interrupted"):
            continue
        found.setdefault(config_hash(cfg), sub)
    return found


def obtain(specs: list[RunSpec], *, from_dir: str | Path | None = None,
           save_to: Path | None = None,
           say: Callable[[str], None] = lambda line: None) -> dict[str, Obtained]:
    """Every spec's run: read from ``from_dir`` when a run folder there has the same
    resolved configuration, else run; either way its folder goes to ``save_to/key``
    (a run made here without figures, a run read as it was).

    Raises
    ------
    ConfigError
        ``from_dir`` is not a directory (naming ``--from``), or a spec does not resolve.
    """
    from ..api import check_run, execute, load_run

    resolved = [(s, s.resolve()) for s in specs]
    for _, cfg in resolved:
        check_run(cfg)
    index: dict[str, Path] = {}
    if from_dir is not None:
        from_dir = Path(from_dir)
        if not from_dir.is_dir():
            raise ConfigError(f"--from {from_dir}: not a directory")
        index = _index(from_dir)
    out: dict[str, Obtained] = {}
    for i, (spec, cfg) in enumerate(resolved):
        h = config_hash(cfg)
        if h in index:
            out[spec.key] = Obtained(spec, load_run(index[h]), str(index[h]), 0.0, h)
            if save_to is not None:  # the report keeps its runs (--from may be replaced)
                shutil.copytree(index[h], save_to / spec.key)
            say(f"report: {spec.key}: read {index[h]}")
            continue
        t0 = time.perf_counter()
        run = execute(cfg)
        wall = time.perf_counter() - t0
        if run.interrupted:
            raise KeyboardInterrupt
        if save_to is not None:
            run.save(save_to / spec.key, figures=False)
        out[spec.key] = Obtained(spec, run, "run", wall, h)
        say(f"report: {spec.key}: ran in {wall:.1f} s ({i + 1}/{len(resolved)})")
    return out
