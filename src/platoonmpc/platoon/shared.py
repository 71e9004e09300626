"""Per-message work that the cars of one process share instead of repeating it.

Every receiver of a broadcast decodes the same bytes and checks the same plan's physics;
the followers of a platoon in one process also reconstruct it on the same reference, at
the same time, on the same horizon and from the same previous reconstruction (the
leader's plan in a PLF platoon: N − 1 times per step). :class:`SharedWork` does each of
these once per distinct input and hands every later receiver the same immutable result:
a memo of pure functions, so what a car computes from it is what it would compute alone.
It is never a channel between cars: every key holds the whole input (the payload's bytes,
the very message, reference and configuration objects, the numbers), and an entry keeps
those objects alive so that no key can come to name another object.

Malformed bytes are not remembered: they are decoded (and rejected) every time. The memo
is bounded (the oldest half is dropped when full) and thread-safe (two runs in the threads
of one campaign worker may share it).
"""

from __future__ import annotations

import threading

import numpy as np

from ..comm.message import V2VMessage
from ..comm.plausibility import PlausibilityChecker
from .neighbour import NeighbourPrediction, reconstruct

__all__ = ["SharedWork", "SHARED"]

try:  # np.interp's compiled core for float arrays (np.interp adds only argument checks)
    from numpy._core.multiarray import interp as _interp
except ImportError:  # pragma: no cover - another NumPy layout
    _interp = np.interp

_HORIZONS: dict = {}  # (n_nodes, Ts) -> read-only (node numbers, node times [s])


def _horizon(n: int, Ts: float):
    """A receiver's node numbers ``0 … n − 1`` and node times ``i·Ts`` (kept)."""
    got = _HORIZONS.get((n, Ts))
    if got is None:
        steps = np.arange(n)
        got = (steps, steps * Ts)
        for a in got:
            a.setflags(write=False)
        _HORIZONS[(n, Ts)] = got
    return got


class _Memo:
    """A bounded dictionary; ``put`` drops the oldest half of the entries when full.

    A single lookup or insertion of a dictionary is atomic, so ``get`` and ``put`` take
    no lock; only the dropping does (one thread drops, and an entry another thread has
    just dropped is skipped).
    """

    def __init__(self, size: int):
        self._d: dict = {}
        self._size = int(size)
        self._lock = threading.Lock()
        self.get = self._d.get  # (the dictionary's own: ``clear`` keeps the object)

    def put(self, key, value) -> None:
        d = self._d
        if len(d) >= self._size:
            with self._lock:
                if len(d) >= self._size:
                    for old in list(d)[: self._size // 2]:
                        d.pop(old, None)
        d[key] = value

    def clear(self) -> None:
        with self._lock:
            self._d.clear()


class SharedWork:
    """Decoding, physics checks and reconstructions of received messages, each done once.

    Parameters
    ----------
    size : int
        Entries kept per kind of work (a few steps' worth of every sender's messages).
    """

    def __init__(self, size: int = 1024):
        self._decoded = _Memo(size)
        self._checked = _Memo(size)
        self._rebuilt = _Memo(size)
        self._after = _Memo(size)

    def decode(self, payload) -> V2VMessage:
        """:meth:`V2VMessage.from_bytes` of ``payload`` (the same object for equal bytes).

        Raises
        ------
        MessageError
            As :meth:`~V2VMessage.from_bytes`, for every malformed payload.
        """
        if type(payload) is not bytes:  # a mutable buffer is no key
            return V2VMessage.from_bytes(payload)
        msg = self._decoded.get(payload)
        if msg is None:
            msg = V2VMessage.from_bytes(payload)
            self._decoded.put(payload, msg)
        return msg

    def check(self, checker: PlausibilityChecker, msg: V2VMessage) -> str | None:
        """``checker.check(msg)``: a function of the message, the checker's configuration
        and the sender's last plan it accepted (:meth:`~PlausibilityChecker.last`)."""
        prev = checker.last(msg.sender)
        key = (id(msg), id(checker.cfg), id(prev))
        hit = self._checked.get(key)
        if hit is not None and hit[0] is msg and hit[1] is checker.cfg and hit[2] is prev:
            return hit[3]
        why = checker.check(msg)
        self._checked.put(key, (msg, checker.cfg, prev, why))
        return why

    def reconstruct(self, msg: V2VMessage, reference, t_now: float, Ts: float, n_nodes: int,
                    s_guess: np.ndarray | None, tail_speed_std_mps: float
                    ) -> NeighbourPrediction:
        """:func:`~.neighbour.reconstruct` (its arrays are read-only, so sharing is safe)."""
        guess = None if s_guess is None else np.asarray(s_guess, dtype=float)
        key = (id(msg), id(reference), float(t_now), float(Ts), int(n_nodes),
               None if guess is None else (guess.shape, guess.tobytes()),
               float(tail_speed_std_mps))
        hit = self._rebuilt.get(key)
        if hit is not None and hit[0] is msg and hit[1] is reference:
            return hit[2]
        p = reconstruct(msg, reference, t_now, Ts, n_nodes, s_guess=guess,
                        tail_speed_std_mps=tail_speed_std_mps)
        self._rebuilt.put(key, (msg, reference, p))
        return p

    def reconstruct_after(self, msg: V2VMessage, reference, t_now: float, Ts: float,
                          n_nodes: int, t_prev: float, prev: NeighbourPrediction,
                          tail_speed_std_mps: float) -> NeighbourPrediction:
        """:meth:`reconstruct` warm-started from ``prev``, the previous reconstruction of
        the sender (made at ``t_prev`` [s] on ``n_nodes`` nodes ``Ts`` apart): the guess
        is ``prev.s`` interpolated at the message's node times. Receivers that share
        ``prev`` (every follower of a PLF platoon has the leader's from here) get the
        result without re-forming the same guess."""
        key = (id(msg), id(reference), float(t_now), float(Ts), int(n_nodes), id(prev),
               float(t_prev), float(tail_speed_std_mps))
        hit = self._after.get(key)
        if hit is not None and hit[0] is msg and hit[1] is reference and hit[2] is prev:
            return hit[3]
        m, n = msg.xy.shape[0], int(n_nodes)
        if m == n and msg.dt == float(Ts) and msg.t_send == float(t_prev):
            guess = prev.s  # the message's nodes are prev's, where np.interp gives prev.s
        else:
            horizon = _horizon(n, float(Ts))
            steps = horizon[0] if m == n else np.arange(m)
            guess = _interp(msg.t_send + msg.dt * steps, float(t_prev) + horizon[1], prev.s)
        # (not through :meth:`reconstruct`'s memo: receivers that share the message and
        # the basis meet in this one, and a key on the guess's bytes costs more than it saves)
        p = reconstruct(msg, reference, t_now, Ts, n_nodes, s_guess=guess,
                        tail_speed_std_mps=tail_speed_std_mps)
        self._after.put(key, (msg, reference, prev, p))
        return p

    def clear(self) -> None:
        """Forget everything."""
        for memo in (self._decoded, self._checked, self._rebuilt, self._after):
            memo.clear()


SHARED = SharedWork()
"""The process's shared work (the cars of :func:`platoonmpc.sim.simulator.build_car`)."""
