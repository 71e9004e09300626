"""The V2V channel between the cars: what is sent, what arrives, and when.

A channel carries message *bytes* (:meth:`V2VMessage.to_bytes`), never objects: what a
car receives is what would have travelled over a radio. The simulator sends each car's
message to the receivers the graph gives (``a_ij = 1``: car i receives from car j,
Section II-A) and, at each control step, hands every car the messages that arrived by
then (PLATOON-DESIGN.md, "Time"): at step k a car computes from messages sent at steps
< k, so the order in which cars are computed cannot matter.

:class:`IdealChannel` delivers every message, unaltered, in time for the receiver's next
control step — the paper's operational regime (Section IV-A). :class:`LossyChannel`
implements the same :class:`Channel` protocol with, per directed link, Bernoulli or
Gilbert–Elliott loss, latency with jitter (hence reordering), duplicates, scheduled
outages and distance-dependent delivery (:class:`~platoonmpc.comm.channel_config.ChannelConfig`).
:func:`make_channel` picks the one a configuration needs.

Both channels also offer ``set_positions(t, {car: (x, y)})``, which the world calls each
step before sending (only distance-dependent delivery uses it), and ``stats()``, per-link
counters as JSON-serialisable dicts (:data:`STAT_KEYS`).
"""

from __future__ import annotations

import math
from collections import defaultdict
from heapq import heappop, heappush
from statistics import NormalDist
from typing import Iterable, Mapping, Protocol

import numpy as np

from .channel_config import (ChannelConfig, DistanceConfig, LatencyConfig, LossConfig,
                             OutageConfig)

__all__ = ["Channel", "ChannelConfig", "DistanceConfig", "IdealChannel", "LatencyConfig",
           "LossConfig", "LossyChannel", "OutageConfig", "STAT_KEYS", "combine_stats",
           "make_channel"]

T_EPS = 1e-9
"""Tolerance on times [s]: a message arriving at ``t + T_EPS`` counts as arrived at ``t``
(control instants ``k·T_s`` carry rounding), and an outage window is
``[t_start_s − T_EPS, t_end_s − T_EPS)``."""

STAT_KEYS = ("sent", "delivered", "duplicates", "lost_random", "lost_outage",
             "lost_distance", "in_flight", "latency_mean_ms", "latency_std_ms",
             "latency_min_ms", "latency_max_ms")
"""Counters of one link in :meth:`LossyChannel.stats`, besides ``sender`` and ``receiver``:
messages handed to the channel (``sent``), copies taken by the receiver (``delivered``,
duplicates included), extra copies made (``duplicates``), messages lost by cause (each to
the first cause that applies: outage, then random loss, then distance), copies scheduled
but not yet taken (``in_flight``), and the latency of the delivered copies [ms] (``None``
before the first)."""


class Channel(Protocol):
    """What the simulator needs of a V2V channel."""

    def send(self, t: float, sender: int, receivers: Iterable[int], payload: bytes) -> None:
        """Broadcast ``payload`` from ``sender`` at time ``t`` [s] to ``receivers``."""

    def receive(self, t: float, receiver: int) -> list[bytes]:
        """The payloads that reached ``receiver`` by time ``t`` [s] and were not yet taken,
        in arrival order."""


class IdealChannel:
    """Lossless, in-order delivery in time for the next control step.

    Attributes
    ----------
    sent, delivered : int
        Payloads handed to the channel (one per receiver) and taken by receivers.
    """

    def __init__(self) -> None:
        self._queues: dict[int, list[tuple[int, bytes]]] = defaultdict(list)
        self._sent: dict[tuple[int, int], int] = defaultdict(int)
        self._taken: dict[tuple[int, int], int] = defaultdict(int)
        self.sent = self.delivered = 0

    def send(self, t: float, sender: int, receivers: Iterable[int], payload: bytes) -> None:
        for r in receivers:
            self._queues[r].append((sender, payload))
            self._sent[sender, r] += 1
            self.sent += 1

    def receive(self, t: float, receiver: int) -> list[bytes]:
        out = self._queues.pop(receiver, [])
        for sender, _ in out:
            self._taken[sender, receiver] += 1
        self.delivered += len(out)
        return [payload for _, payload in out]

    def set_positions(self, t: float, positions: Mapping[int, tuple[float, float]]) -> None:
        """Accepted for interface parity with :class:`LossyChannel`; distance plays no
        role here."""

    def stats(self) -> dict:
        """Per-link counters in the schema of :meth:`LossyChannel.stats` (no loss, zero
        latency)."""
        links = []
        for (s, r), n in sorted(self._sent.items()):
            got = self._taken.get((s, r), 0)
            links.append(_record(int(s), int(r), sent=n, delivered=got, in_flight=n - got,
                                 latency=(got, 0.0, 0.0, 0.0, 0.0)))
        return _summary(links)


# Uniforms drawn per message on a link, always all of them whatever the outcome, so that
# an outage or a changed loss setting leaves every other message's fate as it was.
_U_GE, _U_LOSS, _U_DIST, _U_LAT, _U_DUP, _U_DUP_LAT = range(6)
_U_PER_MSG = 6
_BLOCK = 128  # messages' worth of uniforms per refill; the stream does not depend on it

_PHI = NormalDist()


class _Link:
    """State, random stream and counters of one directed link."""

    __slots__ = ("sender", "receiver", "rng", "buf", "pos", "windows", "bad", "t_last",
                 "sent", "lost_random", "lost_outage", "lost_distance", "duplicates",
                 "scheduled", "lat_n", "lat_mean", "lat_m2", "lat_min", "lat_max")

    def __init__(self, seed: int, sender: int, receiver: int,
                 outages: tuple[OutageConfig, ...]) -> None:
        self.sender, self.receiver = sender, receiver
        # One stream per link, keyed by (seed, sender, receiver): a link's draws do not
        # depend on which other links exist or in which order they are used.
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, sender, receiver]))
        self.buf: list[list[float]] = []
        self.pos = 0
        self.windows = [(o.t_start_s - T_EPS, o.t_end_s - T_EPS)
                        for o in outages if o.covers(sender, receiver)]
        self.bad = False
        self.t_last: float | None = None
        self.sent = self.lost_random = self.lost_outage = self.lost_distance = 0
        self.duplicates = self.scheduled = 0
        self.lat_n, self.lat_mean, self.lat_m2 = 0, 0.0, 0.0
        self.lat_min, self.lat_max = math.inf, -math.inf

    def uniforms(self) -> list[float]:
        """The next message's ``_U_PER_MSG`` uniforms on [0, 1)."""
        if self.pos == len(self.buf):
            self.buf = self.rng.random((_BLOCK, _U_PER_MSG)).tolist()
            self.pos = 0
        self.pos += 1
        return self.buf[self.pos - 1]

    def in_outage(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.windows)

    def record_latency(self, lat_s: float) -> None:
        # Welford's update: latencies of ~0.05 s over 10⁶ messages lose nothing.
        self.lat_n += 1
        d = lat_s - self.lat_mean
        self.lat_mean += d / self.lat_n
        self.lat_m2 += d * (lat_s - self.lat_mean)
        self.lat_min = min(self.lat_min, lat_s)
        self.lat_max = max(self.lat_max, lat_s)

    def record(self) -> dict:
        got = self.lat_n
        return _record(self.sender, self.receiver, sent=self.sent, delivered=got,
                       duplicates=self.duplicates, lost_random=self.lost_random,
                       lost_outage=self.lost_outage, lost_distance=self.lost_distance,
                       in_flight=self.scheduled - got,
                       latency=(got, self.lat_mean, self.lat_m2, self.lat_min, self.lat_max))


class LossyChannel:
    """A seeded V2V channel with loss, bursts, latency, duplicates, outages and distance.

    Each directed link (sender → receiver) has its own random stream, derived from
    ``(seed, sender, receiver)``, and its own Gilbert–Elliott state, so the fate of a
    message depends only on the seed, its link, its send time and the link's earlier
    messages — not on other links nor on the order in which links are used. The model is
    that of :mod:`platoonmpc.comm.channel_config`; outages and the Gilbert–Elliott state
    are evaluated at the send time, a delivered copy arrives at send time + latency.

    Parameters
    ----------
    cfg : ChannelConfig, optional
        The channel model (default: ideal, then delivery equals :class:`IdealChannel`'s).
    seed : int
        Non-negative seed of all links' streams.

    Attributes
    ----------
    sent, delivered : int
        Messages handed to the channel (one per receiver) and copies taken by receivers.

    Notes
    -----
    With distance-dependent delivery the world must call :meth:`set_positions` before the
    first :meth:`send` and should call it every step; the latest positions are used.
    """

    def __init__(self, cfg: ChannelConfig | None = None, seed: int = 0) -> None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.cfg = cfg = cfg if cfg is not None else ChannelConfig()
        self.seed = int(seed)
        self.sent = self.delivered = 0
        self._links: dict[tuple[int, int], _Link] = {}
        self._inbox: dict[int, list] = {}
        self._seq = 0  # breaks arrival-time ties in send order, as IdealChannel does
        self._pos: dict[int, tuple[float, float]] = {}
        loss = cfg.loss
        self._p = loss.p if loss.model == "bernoulli" else 0.0
        self._ge = loss.model == "gilbert_elliott"
        if self._ge:
            self._pi_bad = loss.pi_bad
            self._rate = 1.0 / loss.mean_good_s + 1.0 / loss.mean_bad_s  # [1/s]
            self._p_good, self._p_bad = loss.p_good, loss.p_bad
        self._lat_mean = cfg.latency.mean_ms * 1e-3  # [s]
        self._lat_sd = cfg.latency.jitter_ms * 1e-3  # [s]
        # Inverse transform of the normal truncated to latency ≥ 0: u ↦ Φ⁻¹(a + u(1 − a)).
        self._lat_a = _PHI.cdf(-self._lat_mean / self._lat_sd) if self._lat_sd > 0 else 0.0
        self._dup = cfg.duplicate_p
        self._dist = cfg.distance

    # ------------------------------------------------------------------ protocol
    def send(self, t: float, sender: int, receivers: Iterable[int], payload: bytes) -> None:
        """Hand ``payload``, sent by ``sender`` at ``t`` [s], to the link to each receiver.

        Raises
        ------
        ValueError
            Send times that decrease on a link, or (distance-dependent delivery) a car
            whose position was never given.
        """
        t = float(t)
        for r in receivers:
            link = self._links.get((sender, r))
            if link is None:
                link = self._new_link(sender, r)
            self._send_one(link, t, payload)

    def receive(self, t: float, receiver: int) -> list[bytes]:
        """The payloads whose arrival time is ≤ ``t`` + :data:`T_EPS` [s], not yet taken,
        in arrival order (ties in send order)."""
        heap = self._inbox.get(receiver)
        out: list[bytes] = []
        if not heap:
            return out
        limit = t + T_EPS
        while heap and heap[0][0] <= limit:
            arrival, _, link, t_send, payload = heappop(heap)
            link.record_latency(arrival - t_send)
            out.append(payload)
        self.delivered += len(out)
        return out

    # ------------------------------------------------------------------ world
    def set_positions(self, t: float, positions: Mapping[int, tuple[float, float]]) -> None:
        """Planar positions ``{car: (x, y)}`` [m] of the cars at time ``t`` [s]; cars not
        listed keep their last position."""
        for car, (x, y) in positions.items():
            self._pos[int(car)] = (float(x), float(y))

    def stats(self) -> dict:
        """Counters per link and in total, JSON-serialisable.

        Returns
        -------
        dict
            ``{"total": {...}, "links": [{"sender": j, "receiver": i, ...}, ...]}``, the
            links sorted by (sender, receiver), each with the keys of :data:`STAT_KEYS`;
            ``total`` sums the counts and pools the latencies of all links.
        """
        return _summary([self._links[k].record() for k in sorted(self._links)])

    # ------------------------------------------------------------------ internals
    def _new_link(self, sender: int, receiver: int) -> _Link:
        for name, car in (("sender", sender), ("receiver", receiver)):
            if isinstance(car, bool) or not isinstance(car, (int, np.integer)) or car < 0:
                raise ValueError(f"{name} must be a non-negative integer car id, got {car!r}")
        link = _Link(self.seed, int(sender), int(receiver), self.cfg.outages)
        self._links[sender, receiver] = link
        return link

    def _send_one(self, link: _Link, t: float, payload: bytes) -> None:
        if link.t_last is not None and t < link.t_last - T_EPS:
            raise ValueError(f"send time {t:g} s on link {link.sender}→{link.receiver} "
                             f"precedes its previous message ({link.t_last:g} s)")
        u = link.uniforms()
        link.sent += 1
        self.sent += 1
        bad = self._advance_ge(link, t, u[_U_GE]) if self._ge else False
        link.t_last = t
        pdr = self._pdr(link) if self._dist is not None else 1.0
        if link.windows and link.in_outage(t):
            link.lost_outage += 1
            return
        p_loss = (self._p_bad if bad else self._p_good) if self._ge else self._p
        if u[_U_LOSS] < p_loss:
            link.lost_random += 1
            return
        if u[_U_DIST] >= pdr:
            link.lost_distance += 1
            return
        self._schedule(link, t, t + self._latency(u[_U_LAT]), payload)
        if u[_U_DUP] < self._dup:
            link.duplicates += 1
            self._schedule(link, t, t + self._latency(u[_U_DUP_LAT]), payload)

    def _advance_ge(self, link: _Link, t: float, u: float) -> bool:
        """Draw the link's Gilbert–Elliott state at ``t`` from its state at the previous
        message: ``P(bad) = π_b + (1_bad − π_b) e^{−(λ_gb + λ_bg) Δt}``, the exact
        two-state transition over Δt, so the statistics do not depend on the send rate."""
        if link.t_last is None:
            p_bad = self._pi_bad
        else:
            decay = math.exp(-self._rate * max(t - link.t_last, 0.0))
            p_bad = self._pi_bad + ((1.0 if link.bad else 0.0) - self._pi_bad) * decay
        link.bad = u < p_bad
        return link.bad

    def _pdr(self, link: _Link) -> float:
        try:
            xs, ys = self._pos[link.sender]
            xr, yr = self._pos[link.receiver]
        except KeyError as err:
            raise ValueError(f"distance-dependent delivery needs the position of car "
                             f"{err.args[0]}: call set_positions before send") from None
        return self._dist.pdr(math.hypot(xr - xs, yr - ys))

    def _latency(self, u: float) -> float:
        """Latency [s] from a uniform ``u``: the normal (mean, jitter) truncated to ≥ 0."""
        if self._lat_sd == 0.0:
            return self._lat_mean
        a = self._lat_a
        # Clamp into (0, 1): u = 0 with a = 0 (deep truncation underflows) has no quantile.
        q = min(max(a + u * (1.0 - a), 1e-300), 1.0 - 2.0 ** -53)
        return max(self._lat_mean + self._lat_sd * _PHI.inv_cdf(q), 0.0)

    def _schedule(self, link: _Link, t_send: float, arrival: float, payload: bytes) -> None:
        heap = self._inbox.get(link.receiver)
        if heap is None:
            heap = self._inbox[link.receiver] = []
        self._seq += 1
        heappush(heap, (arrival, self._seq, link, t_send, payload))
        link.scheduled += 1


def make_channel(cfg: ChannelConfig | None = None, seed: int = 0) -> IdealChannel | LossyChannel:
    """The channel ``cfg`` describes: :class:`IdealChannel` when it is ideal
    (:attr:`ChannelConfig.is_ideal`, also for ``None``), else :class:`LossyChannel`."""
    if cfg is None or cfg.is_ideal:
        return IdealChannel()
    return LossyChannel(cfg, seed)


# ---------------------------------------------------------------------- statistics
def combine_stats(parts: Iterable[Mapping]) -> dict:
    """The ``stats()`` of several channels with disjoint links as one, in the same schema:
    the networked mode's receivers each model their own incoming links. Each link's
    latency moments are recovered from its mean, std, min and max (exact to rounding)."""
    links = []
    for part in parts:
        for row in part.get("links", ()):
            row = dict(row)
            n = int(row["delivered"])
            if n and row.get("latency_mean_ms") is not None:
                mean, sd = 1e-3 * row["latency_mean_ms"], 1e-3 * row["latency_std_ms"]
                row["_latency"] = (n, mean, n * sd * sd, 1e-3 * row["latency_min_ms"],
                                   1e-3 * row["latency_max_ms"])
            else:
                row["_latency"] = (0, 0.0, 0.0, math.inf, -math.inf)
            links.append(row)
    links.sort(key=lambda r: (r["sender"], r["receiver"]))
    return _summary(links)


def _record(sender: int, receiver: int, *, sent: int, delivered: int, in_flight: int,
            latency: tuple[int, float, float, float, float], duplicates: int = 0,
            lost_random: int = 0, lost_outage: int = 0, lost_distance: int = 0) -> dict:
    """One link's stats row; ``latency`` is (count, mean [s], M2 [s²], min, max [s])."""
    row = dict(sender=sender, receiver=receiver, sent=sent, delivered=delivered,
               duplicates=duplicates, lost_random=lost_random, lost_outage=lost_outage,
               lost_distance=lost_distance, in_flight=in_flight)
    row.update(_latency_fields(*latency))
    row["_latency"] = latency  # for pooling in _summary, removed there
    return row


def _latency_fields(n: int, mean: float, m2: float, lo: float, hi: float) -> dict:
    if n == 0:
        return dict(latency_mean_ms=None, latency_std_ms=None, latency_min_ms=None,
                    latency_max_ms=None)
    return dict(latency_mean_ms=1e3 * mean, latency_std_ms=1e3 * math.sqrt(m2 / n),
                latency_min_ms=1e3 * lo, latency_max_ms=1e3 * hi)


def _summary(links: list[dict]) -> dict:
    """``{"total": ..., "links": links}``, pooling the links' latencies (Chan et al.)."""
    total = {k: sum(row[k] for row in links) for k in STAT_KEYS if not k.startswith("lat")}
    n, mean, m2, lo, hi = 0, 0.0, 0.0, math.inf, -math.inf
    for row in links:
        nb, mb, m2b, lob, hib = row.pop("_latency")
        if nb == 0:
            continue
        d = mb - mean
        n_new = n + nb
        mean += d * nb / n_new
        m2 += m2b + d * d * n * nb / n_new
        n, lo, hi = n_new, min(lo, lob), max(hi, hib)
    total.update(_latency_fields(n, mean, m2, lo, hi))
    return {"total": total, "links": links}
