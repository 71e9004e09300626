"""String stability through sensor noise: a manoeuvre's propagation down the string,
measured against the run's undisturbed twin (common random numbers).

The platoon's string-stability ratio ``max_i ‖e_i‖₂ / ‖e_{i−1}‖₂`` over the spacing
errors ``e_i = s_{i−1} − s_i − d0`` (:func:`~platoonmpc.sim.platoon_metrics.string_stability_ratio`)
asks whether the oscillation the leader's manoeuvre causes decays along the string (paper
Section IV-A, Fig. 2). That is all it measures when nothing else moves the gaps. With
every car seeing itself through noisy sensors (``scenario.sensing``), each car also
puts its own estimation error into its gap and its follower's. That floor does not decay
along the string: with ``e_i = G e_{i−1} + n_i`` and independent ``n_i`` of equal size,
``‖e_i‖² = |G|² ‖e_{i−1}‖² + ‖n_i‖² > ‖e_{i−1}‖²`` wherever the floor dominates, so the
ratio exceeds 1 for *every* string-stable platoon once the manoeuvre's response at the
rear falls below the noise (RTK sensing: ≈ 30 mm RMS per gap).

:func:`measure` therefore also runs the twin: the same configuration with the same seeds
(plant, sensors, channel and radar draw their noise per step whatever the state) but
without the leader's manoeuvre (:func:`undisturbed`: its speed profile held at ``v0``, no
lane change). The difference ``e_i − e_i^twin`` cancels the shared noise realisation to
first order and keeps the manoeuvre's response; the norm ratio of those differences is the
manoeuvre's string stability (``string_stability_ratio_manoeuvre``). With ideal sensing
the twin's errors are only what the road's geometry causes, and the two ratios agree
closely (tested).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import ConfigError
from .platoon_metrics import spacing_errors, string_stability_ratio
from .scenario import RunConfig

__all__ = ["undisturbed", "manoeuvre_response", "measure"]


def undisturbed(run: RunConfig) -> RunConfig:
    """The twin of a platoon run without the leader's manoeuvre: every field and seed the
    same, the leader's speed profile held at ``scenario.speed.v0`` (no ramp, steps or
    stop) and no lane change.

    Raises
    ------
    ConfigError
        The run has one car, or its leader makes no manoeuvre (nothing to propagate).
    """
    sc = run.scenario
    if sc.platoon is None or sc.platoon.cars < 3:
        raise ConfigError("scenario.platoon.cars: string stability needs at least 3 cars "
                          "(two followers), got "
                          f"{1 if sc.platoon is None else sc.platoon.cars}")
    held = type(sc.speed)(v0=sc.speed.v0, v1=sc.speed.v0)
    if held == sc.speed and sc.lane_change is None:
        raise ConfigError("scenario.speed: the leader makes no manoeuvre (its speed is held "
                          f"at v0 = {sc.speed.v0} m/s and there is no lane_change), so there "
                          "is nothing to propagate down the string")
    return run.replace(scenario=sc.replace(speed=held, lane_change=None))


def manoeuvre_response(logs: Sequence[dict], twin_logs: Sequence[dict], d0: float) -> dict:
    """The manoeuvre's part of the spacing errors and its string-stability ratio.

    Parameters
    ----------
    logs, twin_logs : sequence of dict
        Per-car logs (leader first, each with ``"s"``) of a run and of its
        :func:`undisturbed` twin, of equal length.
    d0 : float
        The desired CoG gap [m].

    Returns
    -------
    dict
        ``string_stability_ratio`` (the run's own, noise included),
        ``string_stability_ratio_manoeuvre`` (of ``e_i − e_i^twin``),
        ``spacing_error_rms_m``, ``twin_spacing_error_rms_m`` and
        ``manoeuvre_error_rms_m`` (one per follower) [m].
    """
    e, e0 = spacing_errors(logs, d0), spacing_errors(twin_logs, d0)
    if e.shape != e0.shape:
        raise ValueError(f"the run and its twin differ in shape: {e.shape} vs {e0.shape}")
    d = e - e0
    rms = lambda x: [float(v) for v in np.sqrt(np.mean(x**2, axis=1))]  # noqa: E731
    return {"string_stability_ratio": string_stability_ratio(e),
            "string_stability_ratio_manoeuvre": string_stability_ratio(d),
            "spacing_error_rms_m": rms(e), "twin_spacing_error_rms_m": rms(e0),
            "manoeuvre_error_rms_m": rms(d)}


def measure(run: RunConfig, *, progress: bool = False) -> dict:
    """Simulate ``run`` and its :func:`undisturbed` twin and return
    :func:`manoeuvre_response` (plus ``twin``: the twin's scenario as JSON).

    Raises
    ------
    ConfigError
        As :func:`undisturbed`.
    """
    from .simulator import simulate

    twin = undisturbed(run)
    logs = simulate(run, progress=progress).logs
    twin_logs = simulate(twin, progress=progress).logs
    out = manoeuvre_response(logs, twin_logs, run.scenario.platoon.d0_m)
    out["twin"] = twin.scenario.model_dump(mode="json")
    return out
