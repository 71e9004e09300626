"""A received V2V message as progress along the receiver's reference (Section II-A).

"The receiving vehicles then reconstruct the corresponding curvilinear progress along the
common centerline from the communicated planar information": :func:`reconstruct` projects
the sender's predicted positions onto the receiver's reference path, turns their planar
covariances into progress standard deviations with eq. (13), and re-samples both on the
receiver's own horizon ``t_now + i·T_s``. The result, a :class:`NeighbourPrediction`,
is the front-car progress mean and σ of the rear-end chance constraint (Section III-B 3)
and the neighbour progress ``s_j`` of the cooperative reference, eq. (2).

Timing follows the platoon design: at step k a receiver holds ``m_j(k − m)``, m ≥ 1, so a
message is generally older than the receiver's step; with ``dt = T_s`` it is shifted by
exactly m stages and its last m stages are extrapolated (constant speed, growing
variance).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..comm.message import Regime, V2VMessage, node_numbers, zero_covariances
from ..mpc.uncertainty import progress_std
from ..road import _native
from ..road.centerline import Centerline

_FUTURE_TOL_S = 1e-9   # clock rounding allowed between t_send and t_now [s]
_SNAP = 1e-9           # message-node fraction below which a time is taken as the node


@dataclass(frozen=True)
class NeighbourPrediction:
    """A neighbour's plan re-expressed on the receiver's reference and horizon (its
    arrays are read-only: one prediction may serve several receivers,
    :mod:`platoonmpc.platoon.shared`).

    Attributes
    ----------
    sender, seq : int
        From the message.
    regime : Regime
        The sender's GDU regime.
    length_m, width_m : float
        Sender body length and width [m].
    age_s : float
        ``t_now − t_send`` [s], ≥ 0 (up to 1e-9 s of clock rounding).
    s : ndarray (n_nodes,)
        Progress mean [m] on the receiver's reference at ``t_now + i·T_s``. On a closed
        reference it is unwrapped (monotone across the lap boundary, may exceed L); on
        an open one the extrapolated tail may run past L (positions beyond an end
        project onto it).
    sigma_s : ndarray (n_nodes,)
        Its standard deviation [m]: eq. (13) on the sender's covariance, interpolated in
        variance, grown beyond the message's last node.
    e_c : ndarray (n_nodes,)
        Contouring offset [m, left positive] of the sender's positions from the
        reference, interpolated in time and held beyond the last node.
    formation_offset_m, speed_mps : float
        From the message: how far behind its formation slot the sender means to be [m],
        and its speed [m/s].
    """

    sender: int
    seq: int
    regime: Regime
    length_m: float
    width_m: float
    age_s: float
    s: np.ndarray
    sigma_s: np.ndarray
    e_c: np.ndarray
    formation_offset_m: float = 0.0
    speed_mps: float = 0.0


def reconstruct(msg: V2VMessage, reference: Centerline, t_now: float, Ts: float,
                n_nodes: int, *, s_guess: np.ndarray | None = None,
                tail_speed_std_mps: float = 0.5,
                min_denominator: float = 0.5) -> NeighbourPrediction:
    """Progress mean and σ of a neighbour's broadcast plan on the receiver's horizon.

    1. Every message position is projected onto ``reference`` (one vectorised call,
       warm-started with ``s_guess``); on a closed reference the node progresses are
       unwrapped so they increase along the plan.
    2. σ_s² = τᵀ Σ^xy τ / max(1 − κ e_c, c)², eq. (13) with the clamp c =
       ``min_denominator`` (:func:`~platoonmpc.mpc.uncertainty.progress_std`), τ and κ
       of ``reference`` at the projected progress.
    3. Node j of the message is at ``t_send + j·dt``; the receiver's node i at
       ``t_now + i·T_s``. Inside the message's span s and σ_s² are interpolated linearly
       in time (a time within 1e-9 dt of a node takes the node's values exactly). Beyond
       the last node, at τ seconds past it, s grows at the speed of the last two nodes
       clamped at ≥ 0 (cars do not reverse) and σ_s² = σ²_last + (σ_v τ)², σ_v =
       ``tail_speed_std_mps``.

    Parameters
    ----------
    msg : V2VMessage
        The received broadcast.
    reference : Centerline
        The receiver's reference path (the common centerline or its lane).
    t_now : float
        The receiver's step time [s] (its node 0).
    Ts : float
        The receiver's node spacing [s], > 0.
    n_nodes : int
        Number of receiver nodes (its N + 1), ≥ 1.
    s_guess : array_like (msg.n_nodes,), optional
        Progress [m] per *message* node to warm-start the projection (e.g. the previous
        reconstruction of the same sender); without it a global projection. On a closed
        reference the result is also put on the lap of ``s_guess[0]``; without a guess
        node 0 lies in [0, L).
    tail_speed_std_mps : float
        Speed standard deviation σ_v [m/s] that grows the variance beyond the plan, ≥ 0.
    min_denominator : float
        Clamp c ∈ (0, 1] of eq. (13)'s 1 − κ e_c.

    Returns
    -------
    NeighbourPrediction

    Raises
    ------
    ValueError
        If the message is from the future (``t_send > t_now + 1e-9``), or ``Ts``,
        ``n_nodes``, ``s_guess``, ``tail_speed_std_mps`` or ``min_denominator`` are out
        of range.
    """
    age = float(t_now) - msg.t_send
    if age < -_FUTURE_TOL_S:
        raise ValueError(f"message from sender {msg.sender} (seq {msg.seq}) is from the "
                         f"future: t_send = {msg.t_send!r} s > t_now = {t_now!r} s")
    if not Ts > 0:
        raise ValueError(f"Ts must be > 0 s, got {Ts!r}")
    if int(n_nodes) < 1:
        raise ValueError(f"n_nodes must be >= 1, got {n_nodes!r}")
    if not tail_speed_std_mps >= 0:
        raise ValueError(f"tail_speed_std_mps must be >= 0, got {tail_speed_std_mps!r}")
    if not 0 < min_denominator <= 1:  # (progress_std's check, also for a zero covariance)
        raise ValueError(f"min_denominator must be in (0, 1], got {min_denominator}")
    m = msg.xy.shape[0]
    if s_guess is not None:
        s_guess = np.asarray(s_guess, dtype=float)
        if s_guess.shape != (m,):
            raise ValueError(f"s_guess must have shape ({m},) (one per message node), "
                             f"got {s_guess.shape}")

    # eq. (13) of zero covariances is 0 whatever the path (its denominator is >= c): the
    # frame at the plan is needed only with covariances
    has_cov = msg.cov is not zero_covariances(m) and bool(msg.cov.any())
    if s_guess is None:
        fr = reference.project(msg.xy)
        frame = None
    else:  # warm: Newton on the compiled frame, which it returns (no second evaluation)
        fr, frame = reference.project_near(msg.xy, s_guess, frame=has_cov)
    s = fr.s
    if reference.closed:
        s = _unwrap(s, reference.length,
                    None if s_guess is None else float(s_guess[0]))
    if has_cov:
        if frame is None:
            frame = reference.frame(s)
        var = progress_std(msg.cov, frame.tangent, frame.kappa, fr.e_c, min_denominator) ** 2
    else:
        var = np.zeros(m)

    u, beyond, tail_var = _resampling(age, int(n_nodes), float(Ts), msg.dt, m,
                                      float(tail_speed_std_mps))
    nodes = node_numbers(m)
    # np.interp holds the last value beyond the span; the tail terms vanish inside it.
    got = _native.resample(u, beyond, tail_var, nodes, s, var, fr.e_c, msg.dt)
    if got is not None:  # one native call, the operations below
        s_out, sigma_s, e_c = got
    else:
        v_last = max((s[-1] - s[-2]) / msg.dt, 0.0)
        s_out = np.interp(u, nodes, s) + v_last * beyond
        var_out = np.interp(u, nodes, var) + tail_var
        e_c = np.interp(u, nodes, fr.e_c)
        sigma_s = np.sqrt(var_out)
    for a in (s_out, sigma_s, e_c):  # a prediction is shared (platoon.shared): immutable
        a.setflags(write=False)
    p = object.__new__(NeighbourPrediction)  # the frozen dataclass's fields, set at once
    p.__dict__.update(sender=msg.sender, seq=msg.seq, regime=msg.regime, length_m=msg.length_m,
                      width_m=msg.width_m, age_s=max(age, 0.0), s=s_out, sigma_s=sigma_s,
                      e_c=e_c, formation_offset_m=msg.formation_offset_m,
                      speed_mps=msg.speed_mps)
    return p


_RESAMPLING: dict = {}   # (age, n_nodes, Ts, dt, m, σ_v) -> read-only (u, beyond, tail var)


def _resampling(age: float, n_nodes: int, Ts: float, dt: float, m: int, sigma_v: float):
    """The receiver's node times in message-node units ``u``, their time past the last
    message node ``beyond`` [s] and the tail variance ``(σ_v beyond)²`` [m²] (memoised:
    every message of one step has the same age, and so has every receiver's copy)."""
    key = (age, n_nodes, Ts, dt, m, sigma_v)
    hit = _RESAMPLING.get(key)
    if hit is not None:
        return hit
    # Receiver times in message-node units; snapping removes the clock rounding of
    # t_now − t_send so that an m-step-old message is shifted by exactly m nodes.
    u = (age + np.arange(n_nodes) * Ts) / dt
    r = np.rint(u)
    u = np.where(np.abs(u - r) < _SNAP, r, u)
    beyond = np.maximum(u - (m - 1), 0.0) * dt
    tail_var = (sigma_v * beyond) ** 2
    for a in (u, beyond, tail_var):
        a.setflags(write=False)
    if len(_RESAMPLING) >= 256:
        _RESAMPLING.clear()
    _RESAMPLING[key] = hit = (u, beyond, tail_var)
    return hit


def _unwrap(s: np.ndarray, length: float, anchor: float | None) -> np.ndarray:
    """Closed-path progress [m] in [0, L) made continuous along the plan.

    Adds whole laps only (so a plan that does not cross the lap boundary is returned
    unchanged): one more at every backward jump of more than half a lap, which consecutive
    nodes of a real car never make otherwise. With an ``anchor`` [m] the first node is
    put on the lap nearest to it.
    """
    laps = np.empty_like(s)
    laps[0] = 0.0 if anchor is None else np.rint((anchor - s[0]) / length)
    laps[1:] = np.rint((s[:-1] - s[1:]) / length)
    return s + length * np.cumsum(laps)


__all__ = ["NeighbourPrediction", "reconstruct"]
