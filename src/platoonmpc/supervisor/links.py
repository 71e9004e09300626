"""Per-link quality from what a car receives (PlatoonSAFE's grading, Hasan et al. [12]).

A car expects each neighbour's broadcast every control period T_s. For each link it
tracks the consecutive periods without a fresh message, the delivery ratio over a
sliding window and the age of the newest message. A link is

* ``GOOD``  — fewer than ``fair_missed`` consecutive misses and the window's delivery
  ratio at least ``fair_ratio``;
* ``FAIR``  — ``fair_missed`` (default 2) or more misses, or the ratio below
  ``fair_ratio``;
* ``POOR``  — ``poor_missed`` (default 8) or more misses, the ratio below ``poor_ratio``,
  or never heard.

A message that fails the plausibility checks counts as a miss, so a link that keeps
sending implausible data is graded like a lossy one.
"""

from __future__ import annotations

from collections import deque
from enum import IntEnum

__all__ = ["LinkQuality", "LinkMonitor"]


class LinkQuality(IntEnum):
    """Grade of one V2V link (higher is worse)."""

    GOOD = 0
    FAIR = 1
    POOR = 2


class LinkMonitor:
    """Quality of the links a car listens to, updated once per control step.

    Parameters
    ----------
    senders : iterable of int
        The cars this car expects messages from.
    Ts : float
        Control (and broadcast) period [s].
    window_s : float
        Length of the delivery-ratio window [s].
    fair_missed, poor_missed : int
        Consecutive missed periods that make a link fair / poor.
    fair_ratio, poor_ratio : float
        Delivery ratios over the window below which a link is fair / poor.
    """

    def __init__(self, senders, Ts: float, *, window_s: float = 2.0, fair_missed: int = 2,
                 poor_missed: int = 8, fair_ratio: float = 0.8, poor_ratio: float = 0.4):
        self.Ts = float(Ts)
        self.n_window = max(int(round(window_s / self.Ts)), 1)
        self.fair_missed, self.poor_missed = int(fair_missed), int(poor_missed)
        self.fair_ratio, self.poor_ratio = float(fair_ratio), float(poor_ratio)
        self._hist = {int(j): deque(maxlen=self.n_window) for j in senders}
        self._missed = {j: None for j in self._hist}  # None: never heard
        self._last_t = {j: None for j in self._hist}

    def update(self, t: float, fresh: dict[int, float]) -> None:
        """Record step ``t`` [s]: ``fresh`` maps each sender heard anew (a plausible
        message newer than any before) to that message's send time [s]."""
        for j, hist in self._hist.items():
            got = j in fresh
            hist.append(got)
            if got:
                self._missed[j], self._last_t[j] = 0, float(fresh[j])
            elif self._missed[j] is not None:
                self._missed[j] += 1

    def missed(self, j: int) -> int | None:
        """Consecutive periods without a fresh message from ``j`` (None: never heard)."""
        return self._missed[j]

    def ratio(self, j: int) -> float:
        """Delivery ratio over the window (periods with a fresh message / periods)."""
        h = self._hist[j]
        return sum(h) / len(h) if h else 0.0

    def age(self, t: float, j: int) -> float | None:
        """Age [s] of the newest message from ``j`` at ``t`` (None: never heard)."""
        return None if self._last_t[j] is None else float(t) - self._last_t[j]

    def quality(self, j: int) -> LinkQuality:
        """The link's grade now (see the module notes)."""
        missed = self._missed[j]
        if missed is None or missed >= self.poor_missed:
            return LinkQuality.POOR
        full = len(self._hist[j]) == self.n_window  # the ratio counts once the window is full
        r = self.ratio(j)
        if full and r < self.poor_ratio:
            return LinkQuality.POOR
        if missed >= self.fair_missed or (full and r < self.fair_ratio):
            return LinkQuality.FAIR
        return LinkQuality.GOOD
