"""The GDU regimes of one car, their transitions, and the gap reference (Section IV).

Regimes (the paper's, Section IV and [12]): **operational** — the cooperative PLF
reference of eq. (2) with the constant gap d0; **degraded** — predecessor-only
information and a larger, time-headway gap d_min + h v; **ACC** (the paper's *unsafe*
regime) — radar and the predecessor Kalman filter only, time headway h ≈ 1.2 s. The
controller is the same in all three; only its reference, constraint data and gap
policy change.

The paper validates the regimes one at a time; the :class:`Supervisor` switches between
them at run time from the link grades (:mod:`.links`): a downgrade happens at once, an
upgrade only after the better grade has held for ``upgrade_dwell_s`` and the car has
spent ``min_dwell_s`` in its regime (hysteresis against flapping on a bursty channel).
The :class:`GapReference` moves the gap toward the regime's policy with bounded rate
and acceleration, so a transition never makes the reference jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from ..comm.message import Regime
from ..config import Frozen
from .links import LinkMonitor, LinkQuality

__all__ = ["GapPolicy", "SupervisorConfig", "Supervisor", "GapReference", "Transition",
           "REGIME_NAMES"]

REGIME_NAMES = {Regime.OPERATIONAL: "operational", Regime.DEGRADED: "degraded",
                Regime.ACC: "acc"}
_BY_NAME = {v: k for k, v in REGIME_NAMES.items()}
Pos = Annotated[float, Field(gt=0)]


class GapPolicy(Frozen):
    """Desired CoG-to-CoG gap ``d_min_m + headway_s · v`` [m] at ego speed v [m/s]."""

    d_min_m: Annotated[float, Field(gt=0, le=200)]
    headway_s: Annotated[float, Field(ge=0, le=5)] = 0.0

    def gap(self, v: float) -> float:
        """The gap [m] at speed ``v`` [m/s]."""
        return self.d_min_m + self.headway_s * max(float(v), 0.0)


class SupervisorConfig(Frozen):
    """The runtime supervisor of every car (beyond the paper)."""

    enabled: bool = Field(True, description="switch regimes from the link grades; false: "
                          "every follower stays in `initial`")
    initial: Literal["operational", "degraded", "acc"] = "operational"
    upgrade_dwell_s: Annotated[float, Field(ge=0, le=60)] = Field(
        3.0, description="how long a better grade must hold before an upgrade [s]")
    min_dwell_s: Annotated[float, Field(ge=0, le=60)] = Field(
        1.0, description="least time in a regime before an upgrade [s]")
    window_s: Annotated[float, Field(gt=0, le=60)] = Field(
        2.0, description="delivery-ratio window of the link grades [s]")
    fair_missed: Annotated[int, Field(ge=1, le=1000)] = 2
    poor_missed: Annotated[int, Field(ge=1, le=1000)] = 8
    fair_ratio: Annotated[float, Field(ge=0, le=1)] = 0.8
    poor_ratio: Annotated[float, Field(ge=0, le=1)] = 0.4
    degraded_gap: GapPolicy = GapPolicy(d_min_m=10.0, headway_s=0.8)
    acc_gap: GapPolicy = GapPolicy(d_min_m=10.0, headway_s=1.2)
    gap_rate_max_mps: Pos = Field(2.0, description="largest rate of the gap reference [m/s]")
    gap_accel_max_mps2: Pos = Field(
        1.0, description="largest change of that rate [m/s²] (comfort: the follower's "
        "extra deceleration while the gap opens)")
    close_rate_mps: Annotated[float, Field(ge=0, le=50)] = Field(
        1.0, description="degraded and ACC: the largest speed [m/s] relative to the "
        "target at which the progress reference closes a gap larger than the policy's "
        "(0: at once, as in operation)")
    open_rate_mps: Annotated[float, Field(ge=0, le=50)] = Field(
        1.0, description="degraded and ACC: the largest speed [m/s] relative to the "
        "target at which the progress reference opens a gap smaller than the policy's "
        "(0: at once; the rear-end chance constraint, not the reference, keeps a car "
        "too close safe)")

    def initial_regime(self) -> Regime:
        return _BY_NAME[self.initial]


@dataclass(frozen=True)
class Transition:
    """One regime change: time [s], car, from, to and why."""

    t: float
    car: int
    old: Regime
    new: Regime
    reason: str

    def as_dict(self) -> dict:
        return {"t": round(self.t, 6), "car": self.car, "from": REGIME_NAMES[self.old],
                "to": REGIME_NAMES[self.new], "reason": self.reason}


class Supervisor:
    """Regime of one follower from its link grades, with hysteresis and dwell.

    Parameters
    ----------
    car_id : int
    cfg : SupervisorConfig
    listens : iterable of int
        The senders of eq. (2) (the graph's neighbours).
    predecessor : int or None
        The car ahead; None (the leader) keeps the leader operational.
    """

    def __init__(self, car_id: int, cfg: SupervisorConfig, listens, predecessor: int | None):
        self.id, self.cfg = int(car_id), cfg
        self.listens = tuple(int(j) for j in listens)
        self.predecessor = predecessor
        self.regime = Regime.OPERATIONAL if predecessor is None else cfg.initial_regime()
        self._since = 0.0          # time the current regime began [s]
        self._better_since = None  # time the target has been better than the regime [s]
        self.transitions: list[Transition] = []

    def target(self, links: LinkMonitor) -> tuple[Regime, str]:
        """The regime the link grades allow now, and why."""
        p = self.predecessor
        q_pred = links.quality(p)
        if q_pred is LinkQuality.POOR:
            return Regime.ACC, f"link {p}->{self.id} poor (missed {links.missed(p)})"
        for j in self.listens:  # the first link of eq. (2) that is not good
            q = q_pred if j == p else links.quality(j)
            if q is not LinkQuality.GOOD:
                return Regime.DEGRADED, (f"link {j}->{self.id} {q.name.lower()} "
                                         f"(missed {links.missed(j)}, ratio {links.ratio(j):.2f})")
        return Regime.OPERATIONAL, "all links good"

    def step(self, t: float, links: LinkMonitor) -> Regime:
        """The regime for step ``t`` [s] (downgrade at once, upgrade after the dwell)."""
        if self.predecessor is None or not self.cfg.enabled:
            return self.regime
        target, why = self.target(links)
        if target > self.regime:  # worse: at once
            self._switch(t, target, why)
        elif target < self.regime:
            if self._better_since is None:
                self._better_since = t
            held = t - self._better_since + 1e-9
            if held >= self.cfg.upgrade_dwell_s and t - self._since + 1e-9 >= self.cfg.min_dwell_s:
                self._switch(t, target, f"{why} for {held:.1f} s")
        else:
            self._better_since = None
        return self.regime

    def _switch(self, t: float, new: Regime, why: str) -> None:
        self.transitions.append(Transition(float(t), self.id, self.regime, new, why))
        self.regime, self._since, self._better_since = new, float(t), None


class GapReference:
    """The gap reference [m]: the regime's policy ``d_min + h v`` at the car's own speed,
    with the policy itself blended smoothly across a transition.

    The speed feedback of a time-headway policy must act at once (a lagged h·v turns the
    spacing loop into an oscillator); what must not jump is the gap at a transition. On
    a regime change (and at the first step, from the gap the car sees) the pair (d_min, h)
    moves from the old to the new policy along a quintic smoothstep λ(τ) over
    ``T = max(15/8 · 1.25 Δ / ṙ_max, √(10/√3 · 1.25 Δ / a_max))``, Δ the gap change at the
    current speed: the blend alone then opens or closes the gap at no more than
    ``gap_rate_max`` and changes that rate by no more than ``gap_accel_max`` (the
    smoothstep's largest slope is 15/8, its largest curvature 10/√3) as long as the speed
    does not change Δ by more than 25 % during the blend. The gap always lies between
    the two policies' gaps at the current speed, so it never falls below the smaller one.
    """

    MARGIN = 1.25  # on Δ: the speed, and with it Δ, changes during a blend

    def __init__(self, cfg: SupervisorConfig, d0: float, Ts: float):
        self.cfg, self.d0, self.Ts = cfg, float(d0), float(Ts)
        self.gap: float | None = None
        self._regime: Regime | None = None
        self._from = self._to = (self.d0, 0.0)
        self._tau = self._T = 0.0
        self._reached: tuple[float, float] | None = None  # the blend's end, once there

    def policy(self, regime: Regime) -> tuple[float, float]:
        """The regime's ``(d_min [m], h [s])`` (operational: d0, 0)."""
        if regime == Regime.OPERATIONAL:
            return self.d0, 0.0
        pol = self.cfg.degraded_gap if regime == Regime.DEGRADED else self.cfg.acc_gap
        return pol.d_min_m, pol.headway_s

    def policy_gap(self, regime: Regime, v: float) -> float:
        """The regime's desired gap [m] at ego speed ``v`` [m/s]."""
        d, h = self.policy(regime)
        return d + h * max(float(v), 0.0)

    def _blend(self) -> tuple[float, float]:
        if self._reached is not None:
            return self._reached
        u = 1.0 if self._T <= 0 else min(self._tau / self._T, 1.0)
        lam = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
        (d_a, h_a), (d_b, h_b) = self._from, self._to
        out = d_a + lam * (d_b - d_a), h_a + lam * (h_b - h_a)
        if u == 1.0:  # τ only grows until the next _start: the blend stays at its end
            self._reached = out
        return out

    def _start(self, old: tuple[float, float], regime: Regime, v: float) -> None:
        c = self.cfg
        self._regime, self._tau, self._reached = regime, 0.0, None
        self._from, self._to = old, self.policy(regime)
        v = max(float(v), 0.0)
        delta = self.MARGIN * abs((self._to[0] - old[0]) + (self._to[1] - old[1]) * v)
        self._T = max(15.0 / 8.0 * delta / c.gap_rate_max_mps,
                      math.sqrt(10.0 / math.sqrt(3.0) * delta / c.gap_accel_max_mps2))

    def step(self, regime: Regime, v: float, n_nodes: int,
             measured: float | None = None) -> np.ndarray:
        """Advance one step; the gap [m] over the horizon at the current speed (the same
        at every node: :meth:`advance`'s)."""
        return np.full(n_nodes, self.advance(regime, v, measured))

    def advance(self, regime: Regime, v: float, measured: float | None = None) -> float:
        """Advance one step; the gap [m] at the current speed (also :attr:`gap`).

        ``measured`` [m], the gap the car sees at its first step, starts the blend there
        (a car that starts off its policy's gap moves to it smoothly too).
        """
        if self._regime is None:
            start = (float(measured), 0.0) if measured is not None and math.isfinite(measured) \
                else self.policy(regime)
            self._start(start, regime, v)
        elif regime != self._regime:
            self._start(self._blend(), regime, v)
        else:
            self._tau += self.Ts
        d, h = self._blend()
        self.gap = d + h * max(float(v), 0.0)
        return self.gap
