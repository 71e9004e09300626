"""V2V plausibility checks at the receiver (beyond the paper; the classes of ETSI TS 103 759).

A message that decodes cleanly (:class:`~platoonmpc.comm.message.V2VMessage` already
rejects malformed bytes, non-finite numbers and non-PSD covariances) can still be wrong:
a faulty or hostile sender. Before a car uses a message it checks

1. **physical range** — the speed between consecutive plan nodes and the acceleration
   between consecutive speeds stay within what a car can do (``v_max_mps``,
   ``a_max_mps2``), the node spacing within (0, 1] s, the body within car sizes;
2. **consistency with the sender's own history** — the new plan's first node lies
   within ``jump_max_m`` of where the last accepted plan of the same sender predicted
   it (while that plan still covers the time; beyond it, this check is skipped);
3. **consistency with the receiver's radar** — for the predecessor, the progress the
   message claims now and the radar track's differ by at most ``radar_gate_m``.

A rejected message is treated as lost (the link monitor counts a miss), so a link
that keeps failing the checks is downgraded like a lossy one; every rejection is
counted by reason.
"""

from __future__ import annotations

from collections import Counter
from typing import Annotated

import numpy as np
from pydantic import Field

from ..config import Frozen
from . import _native
from .message import V2VMessage

__all__ = ["PlausibilityConfig", "PlausibilityChecker"]


class PlausibilityConfig(Frozen):
    """Thresholds of the receiver's checks (ranges validated, errors name the field)."""

    enabled: bool = True
    v_max_mps: Annotated[float, Field(gt=0, le=150)] = Field(
        70.0, description="largest speed between consecutive plan nodes [m/s]")
    a_max_mps2: Annotated[float, Field(gt=0, le=100)] = Field(
        25.0, description="largest acceleration between consecutive node speeds [m/s²]: "
        "above any car's 1.2 g because a real-time (one SQP iteration) plan is only "
        "linearisation-consistent; a genuine plan's last stage reached 20 m/s² in "
        "plf-emergency-braking (a car braking at its horizon's end while starting off)")
    jump_max_m: Annotated[float, Field(gt=0, le=100)] = Field(
        3.0, description="largest distance of a plan's first node from the sender's last "
        "accepted plan at that time [m]")
    radar_gate_m: Annotated[float, Field(gt=0, le=100)] = Field(
        3.0, description="largest difference of the predecessor's claimed and radar-tracked "
        "progress [m] (plus 3 σ of both)")
    body_max_m: Annotated[float, Field(gt=0, le=50)] = Field(
        25.0, description="largest body length or width a sender may claim [m]")


class PlausibilityChecker:
    """The checks of one receiver, with the last accepted message of each sender."""

    def __init__(self, cfg: PlausibilityConfig):
        self.cfg = cfg
        self._last: dict[int, V2VMessage] = {}
        self.rejected = Counter()

    def check_physics(self, msg: V2VMessage) -> str | None:
        """Reason the plan is physically impossible, or None."""
        c = self.cfg
        if not 0 < msg.dt <= 1.0:
            return f"node spacing {msg.dt:g} s outside (0, 1]"
        if msg.length_m > c.body_max_m or msg.width_m > c.body_max_m:
            return f"body {msg.length_m:g} x {msg.width_m:g} m beyond {c.body_max_m:g} m"
        xy = msg.xy
        tops = _native.plan_extremes(xy, msg.dt) if xy.flags.c_contiguous else None
        if tops is not None:  # one native call, the operations below
            top, top_a = tops
            if top > c.v_max_mps:
                return f"speed {top:.1f} m/s beyond {c.v_max_mps:g}"
            if xy.shape[0] >= 3 and top_a > c.a_max_mps2:
                return f"acceleration {top_a:.1f} m/s² beyond {c.a_max_mps2:g}"
            return None
        vel = (xy[1:] - xy[:-1]) / msg.dt             # np.diff, without its overhead
        top = np.hypot(vel[:, 0], vel[:, 1]).max()
        if top > c.v_max_mps:
            return f"speed {top:.1f} m/s beyond {c.v_max_mps:g}"
        if vel.shape[0] >= 2:
            dv = vel[1:] - vel[:-1]
            top = (np.hypot(dv[:, 0], dv[:, 1]) / msg.dt).max()
            if top > c.a_max_mps2:
                return f"acceleration {top:.1f} m/s² beyond {c.a_max_mps2:g}"
        return None

    def check_history(self, msg: V2VMessage) -> str | None:
        """Reason the plan contradicts the sender's last accepted plan, or None."""
        prev = self._last.get(msg.sender)
        if prev is None:
            return None
        u = (msg.t_send - prev.t_send) / prev.dt
        if u < 0 or u > prev.xy.shape[0] - 1:
            return None  # the last plan does not cover this time: nothing to compare
        px, py = _at_node_time(u, prev.xy)
        x, y = msg.xy[0].tolist()
        dx, dy = x - px, y - py
        if abs(dx) + abs(dy) <= 0.5 * self.cfg.jump_max_m:
            return None  # (then the distance, at most this sum, is surely within the bound)
        jump = float(np.hypot(dx, dy))
        if jump > self.cfg.jump_max_m:
            return f"position jump {jump:.1f} m from its last plan"
        return None

    def check_radar(self, s_claimed: float, sigma_claimed: float, s_radar: float,
                    sigma_radar: float) -> str | None:
        """Reason the claimed progress [m] contradicts the radar track's, or None."""
        diff = abs(s_claimed - s_radar)
        if diff <= self.cfg.radar_gate_m:
            return None  # (inside the gate whatever the σ: they only widen it)
        gate = self.cfg.radar_gate_m + 3.0 * float(np.hypot(sigma_claimed, sigma_radar))
        if diff > gate:
            return f"radar track {diff:.1f} m away (gate {gate:.1f} m)"
        return None

    def check(self, msg: V2VMessage) -> str | None:
        """The physics and history checks of a received message: the reason of a
        rejection, or None (then :meth:`remember` it once every check has passed)."""
        if not self.cfg.enabled:
            return None
        return self.check_physics(msg) or self.check_history(msg)

    def last(self, sender: int) -> V2VMessage | None:
        """The last message of ``sender`` that passed every check (None: none yet)."""
        return self._last.get(sender)

    def remember(self, msg: V2VMessage) -> None:
        """``msg`` passed every check: the sender's plan to compare the next one with."""
        self._last[msg.sender] = msg

    def reject(self, why: str) -> None:
        """Count a rejection under its reason class (the text before the numbers)."""
        self.rejected[why.split(" ")[0]] += 1


def _at_node_time(u: float, xy: np.ndarray) -> tuple[float, float]:
    """``np.interp(u, node_numbers(n), xy[:, k])`` for k = 0, 1 at one ``u`` in [0, n − 1],
    in floats (NumPy's operations: the node's value on a node, else slope times the
    offset plus the value)."""
    j = min(int(u), xy.shape[0] - 1)
    if j == xy.shape[0] - 1 or float(j) == u:
        x0, y0 = xy[j].tolist()
        return x0, y0
    (x0, y0), (x1, y1) = xy[j:j + 2].tolist()
    d = u - float(j)
    return (x1 - x0) / 1.0 * d + x0, (y1 - y0) / 1.0 * d + y0
