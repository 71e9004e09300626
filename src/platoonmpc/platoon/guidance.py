"""A follower's progress reference and front-car bound in its GDU regime (Section IV).

One controller core for every regime: what changes is the reference of the cost's
``q_S (s − s_ref)²`` term and the data of the rear-end row (III-B.3).

* **operational** — eq. (2) over the graph's neighbours with the gap d0, each term
  corrected by the broadcast formation offsets (:func:`follower_reference`), so that a
  gap still opening or closing ahead (after a transition) does not pull the car out of
  its slot.
* **degraded** — the predecessor's V2V prediction minus the gap reference g; with a
  radar track, the lower of the two node by node (the links are unhealthy in this
  regime, so the last plan may be stale: beyond the paper).
* **ACC** — the radar/Kalman-filter prediction of the predecessor minus g.

In degraded and ACC the reference removes the error to that target at no more than a
set speed relative to it, a car behind closing and a car too close opening the gap
(:func:`shaped_reference`, beyond the paper); the rear-end row, not the reference, keeps
a car too close safe.

The rear-end row takes, node by node, whichever of the V2V reconstruction and the radar
track gives the *lower* bound ``s − β σ`` (beyond the paper: a stale, lost or
implausible V2V message can never loosen the constraint below what the radar sees); in
ACC only the radar track (V2V only corrects the filter, as in the paper).
"""

from __future__ import annotations

import numpy as np

from ..comm.message import Regime
from . import _native
from .graph import NeighbourWeights

__all__ = ["follower_reference", "front_bound", "formation_offset", "shaped_reference"]


def follower_reference(car_id: int, regime: Regime, weights, listens, heard: dict,
                       predecessor: int, gap: np.ndarray | float, d0: float, track
                       ) -> np.ndarray | None:
    """Progress reference [m] over the horizon, or None when nothing is known ahead.

    Operational: ``Σ_j n_ij (s_j + (j − i) d0 + O_j − O_i)``, eq. (2) with the formation
    offsets O (how far behind its slot each car means to be, broadcast; O_i = O_pred +
    g − d0). In formation every O is 0 and this is eq. (2) exactly; while a gap opens or
    closes somewhere ahead, every term still points at the same slot.

    Parameters
    ----------
    weights : ndarray (n,) or NeighbourWeights
        Row ``car_id`` of the weight matrix, or that row prepared once
        (:class:`~.graph.NeighbourWeights`, a car's every step).
    heard : dict
        Re-aligned neighbour predictions (:class:`~.neighbour.NeighbourPrediction`) by
        sender, already checked for plausibility.
    gap : ndarray (N+1,) or float
        The gap reference g over the horizon [m]; a float: the same at every node.
    track : tuple (s, sigma) or None
        The radar/KF predecessor prediction over the horizon.
    """
    pred = heard.get(predecessor)
    if regime == Regime.OPERATIONAL:
        constant = isinstance(gap, float)
        own = formation_offset(heard, predecessor, gap if constant else float(gap[0]), d0)
        if not isinstance(weights, NeighbourWeights):
            weights = NeighbourWeights(car_id, weights)
        ref = weights.reference({j: heard[j].s + heard[j].formation_offset_m
                                 for j in listens if j in heard}, d0)
        if ref is not None:
            return ref - own if constant else ref - own - (gap - gap[0])
    if regime != Regime.ACC and pred is not None:
        if track is not None:  # degraded: a V2V plan may be stale; the radar is not
            return np.minimum(pred.s, track[0]) - gap
        return pred.s - gap
    if track is not None:
        return track[0] - gap
    if pred is not None:
        return pred.s - gap
    return None


def formation_offset(heard: dict, predecessor: int | None, gap: float, d0: float) -> float:
    """This car's formation offset O_i = O_pred + (g − d0) [m] (0 for the leader; the
    predecessor's O taken as 0 until it is heard)."""
    if predecessor is None:
        return 0.0
    pred = heard.get(predecessor)
    return (0.0 if pred is None else pred.formation_offset_m) + gap - d0


def front_bound(regime: Regime, pred, track, beta: float):
    """``(front_s, front_sigma)`` for the rear-end row, or ``(None, None)``: the more
    conservative of the V2V prediction ``pred`` and the radar ``track`` node by node
    (ACC: the track only, the V2V prediction when there is no track)."""
    if track is not None and (regime == Regime.ACC or pred is None):
        return track
    if pred is None:
        return None, None
    if track is None:
        return pred.s, pred.sigma_s
    got = _native.front_bound(beta, track, pred.s, pred.sigma_s)  # (the lines below)
    if got is not None:
        return got
    s_t, sig_t = track
    use_track = s_t - beta * sig_t < pred.s - beta * pred.sigma_s
    if use_track.all():  # (the common case: the track's bound is the lower at every node)
        return track
    return np.where(use_track, s_t, pred.s), np.where(use_track, sig_t, pred.sigma_s)


def shaped_reference(ref: np.ndarray, s_own: float, regime: Regime, Ts: float,
                     close_rate_mps: float, open_rate_mps: float | None = None,
                     hold: bool = False) -> np.ndarray:
    """Degraded and ACC: the gap's error to its target is removed at a bounded speed
    relative to the target, on both sides, and not closed on a braking predecessor
    (beyond the paper).

    ``ref_k − (e_0 − clip(e_0, −r_o k T_s, r_c k T_s))``, ``e_0 = ref_0 − s_own`` the
    position error now (> 0: the car is behind its target), r_c the closing and r_o the
    opening rate: the reference starts at the car and reaches the target ``ref`` after
    ``|e_0| / r``, moving with the target's speed plus r_c (closing) or minus r_o
    (opening) until then. It is continuous in e_0 (both sides give ``ref`` at e_0 = 0),
    and the position error it leaves the cost at node k is at most ``r k T_s``. With
    ``hold`` (the predecessor filter sees a deceleration beyond its dead-band,
    :attr:`~platoonmpc.estimation.predecessor.PredecessorEstimator.braking`) a car behind
    its target keeps its present gap to it, ``ref_k − e_0``: pure velocity matching.

    Why: the target moves with the predecessor's *predicted* speed, and that prediction
    holds a measured deceleration for only ``decel_hold_s`` (0.5 s) of the 2 s horizon,
    so during a brake the target runs ahead of the real predecessor. With
    ``q_S (s − s_ref)²`` on the raw error the spacing loop is a high-gain position loop
    on a constant gap without the leader's acceleration, which is string-unstable for
    every actuator lag (Rajamani, *Vehicle Dynamics and Control*, 2nd ed., 2012,
    Sec. 7.4): each car's speed error is amplified by the next. Behind, a 2 m error
    closed at full throttle was the reliability campaign's collision; too close, a car
    that took the full error braked harder than its predecessor, fell behind and then
    closed at the target's speed + r_c into a predecessor still braking, so each
    follower dipped further below the leader's speed, the last to a stop
    (``outage-braking`` seed 5 GP off: 13 lane-violation steps, a 5.85 m gap). With the
    bound, the error obeys ``ė = −r sign(e)`` on top of velocity matching: the reference
    differs from the predecessor's predicted speed by at most r, so a follower's
    position error cannot command more than r of extra speed of either sign, and no
    closing at all while the predecessor brakes, when closing is what a lagging follower
    must not do. What keeps a car too close safe is not the reference but the rear-end
    chance constraint (eq. 13) on the radar track, which brakes as hard as the predicted
    front car requires.

    ``open_rate_mps`` None or 0: a car too close keeps ``ref`` (opens at once, the old
    law); ``close_rate_mps`` 0: a car behind keeps ``ref``. Operational regime: ``ref``
    unchanged (eq. 2).
    """
    if regime == Regime.OPERATIONAL:
        return ref
    e0 = float(ref[0]) - float(s_own)
    if hold and e0 > 0:
        return ref - e0
    rate = close_rate_mps if e0 > 0 else (open_rate_mps or 0.0)
    if e0 == 0 or rate <= 0:
        return ref
    k = np.arange(ref.shape[0])
    shrink = np.maximum(abs(e0) - rate * Ts * k, 0.0)
    return ref - (shrink if e0 > 0 else -shrink)
