"""One car as its own process: the :class:`~platoonmpc.platoon.car.Car` on the network.

The process builds the car (:func:`platoonmpc.sim.simulator.build_car`: controller,
estimator, supervisor, filters), announces itself (HELLO, and a liveliness token) and
then does what the world's ticks say (:mod:`.wire`):

* START k: start the car at the true state the tick carries and broadcast its first plan
  (stamped step k − 1), then READY;
* STEP k: apply the V2V messages of step k − 1 or older to its channel model, take what
  the channel delivered by t_k (its inbox), step the car on the tick's state or sensor
  reading and radar return, broadcast the new plan and report the step's record;
* END: apply the last step's messages, send FINAL (counters, transitions, statistics),
  exit 0; ABORT: exit 1.

The channel model is applied here, at the receiver: an :class:`~platoonmpc.comm.channel.
IdealChannel` or :class:`~platoonmpc.comm.channel.LossyChannel` of its own for its
incoming links, whose random streams are keyed by (seed, sender, receiver) as in-process,
so every message has the fate it has in the in-process run. Lockstep: the car waits for
the broadcasts the tick says were made at step k − 1 before it steps (bounded). Real
time: it steps on what has arrived; a tick whose deadline has already passed when the car
gets to it is still stepped (the car's clocks must move on; a step costs ~1 ms, so the
car catches up) though the world has held its last command.

The process stops by itself: at END, at ABORT, when the world's liveliness token goes
away, or when no tick came for ``idle_s``.
"""

from __future__ import annotations

import math
import os
import queue
import secrets
import sys
import threading
import time

from ..comm.channel import make_channel
from ..errors import PlatoonMPCError
from ..sim.scenario import RunConfig
from ..sim.simulator import StepRecord, build_car, build_road, lane_change_reference, positions
from ..threads import blas_threads
from .keys import Keys, config_digest
from .session import open_session, publisher
from .wire import Kind, WireError, decode, encode_report, encode_step, encode_v2v

__all__ = ["CarProcess", "NetError", "MODES"]

MODES = ("lockstep", "realtime")


class NetError(PlatoonMPCError, RuntimeError):
    """A networked run that cannot go on (a process gone, a timeout); names the car."""


def catch_up(estimator, u_applied, t: float) -> int:
    """Bring a car's state estimator to just before a reading at ``t`` [s] that comes
    later than it expects: a car process that missed ticks of a real-time world (which
    held the car's last command meanwhile), or that rejoined a running world and first
    hears of a later step. Each missed step is predicted with ``u_applied`` held (zero
    before the car's first command); returns the number of steps predicted."""
    missed = round((t - estimator.t_) / estimator.Ts) - (u_applied is not None)
    held = [0.0, 0.0] if u_applied is None else u_applied
    for _ in range(max(missed, 0)):
        estimator.step(held, None)
    return max(missed, 0)


class CarProcess:
    """Car ``car_id`` of ``run`` on the Zenoh network (see the module notes).

    Parameters
    ----------
    run : RunConfig
    car_id : int
    run_id : str
        The run's key chunk (:class:`.keys.Keys`).
    mode : {"lockstep", "realtime"}
    listen, connect : list of str
        Zenoh endpoints (:func:`.session.open_session`).
    join_s : float
        How long to wait for the world's START [s].
    idle_s : float
        How long without a tick before giving up [s].
    wait_s : float
        Lockstep: how long to wait for an expected V2V message [s].
    """

    def __init__(self, run: RunConfig, car_id: int, *, run_id: str, mode: str,
                 listen=(), connect=(), join_s: float = 180.0, idle_s: float = 30.0,
                 wait_s: float = 30.0, log=sys.stderr):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        n = run.scenario.n_cars
        if not 0 <= int(car_id) < n:
            raise NetError(f"--id: car {car_id} does not exist (the scenario has cars "
                           f"0..{n - 1})")
        self.run, self.id, self.mode = run, int(car_id), mode
        self.keys = Keys(run_id)
        self.listen, self.connect = list(listen), list(connect)
        self.join_s, self.idle_s, self.wait_s = join_s, idle_s, wait_s
        self.log = log
        self.nonce = secrets.randbits(32) or 1
        self.digest = config_digest(run)
        self.Ts = run.controller.Ts
        self._ticks: queue.Queue = queue.Queue()
        self._v2v: list = []  # (k, sender, payload), arrival order
        self._v2v_lock = threading.Lock()
        self._v2v_new = threading.Condition(self._v2v_lock)
        self._world_gone = threading.Event()
        self._present: set[int] = set()  # car processes whose liveliness token is here
        self.latency_ms: list[float] = []
        self.malformed = self.stale_v2v = self.late_ticks = self.steps = 0
        self._lane_change_s = None
        self._last_t_send: dict[int, float] = {}

    # ------------------------------------------------------------------ entry
    def serve(self) -> int:
        """Run until the end of the run; the exit code (0: the run ended)."""
        with blas_threads(self.run.controller.blas_threads):
            self.road, ref, self.graph = build_road(self.run)
            self.car = build_car(self.run, self.id, ref, self.graph)
            self._receivers = set(self.graph.receivers_of(self.id))
            self.channel = make_channel(self.run.scenario.v2v, self.run.scenario.seed)
            self.session = open_session(listen=self.listen, connect=self.connect)
            try:
                return self._serve()
            finally:
                self.session.close()

    def _serve(self) -> int:
        s, keys = self.session, self.keys
        self._token = s.liveliness().declare_token(keys.car_alive(self.id))
        self._subs = [s.declare_subscriber(keys.tick(self.id), self._on_tick),
                      s.liveliness().declare_subscriber(keys.world_alive, self._on_world,
                                                        history=True)]
        self._subs += [s.declare_subscriber(keys.v2v(j), self._on_v2v)
                       for j in self.graph.senders_of(self.id)]
        self._subs.append(s.liveliness().declare_subscriber(keys.car_alive("*"), self._on_car,
                                                            history=True))
        self._v2v_pub = publisher(s, keys.v2v(self.id), block=self.mode == "lockstep")
        self._report = publisher(s, keys.report(self.id))
        started = False
        t_hello = 0.0
        t_last = time.monotonic()
        while True:
            if self._world_gone.is_set():
                return self._quit("the world went away")
            now = time.monotonic()
            # HELLO (until the world starts us) once every receiver's token is here: a
            # token is declared after its subscribers, on the same link, so our
            # broadcasts will reach them (Zenoh drops samples no subscriber is known for)
            if not started and now >= t_hello and self._receivers <= self._present:
                self._report.put(encode_report(Kind.HELLO, self.id, self.nonce, -1,
                                               time.time(), pid=os.getpid(),
                                               digest=self.digest))
                t_hello = now + 0.5
            limit = self.join_s if not started else self.idle_s
            if now - t_last > limit:
                missing = sorted(self._receivers - self._present)
                if not started and missing:
                    return self._quit(f"car process(es) {missing} did not appear within "
                                      f"{limit:g} s")
                return self._quit(f"no {'START' if not started else 'tick'} from the world "
                                  f"for {limit:g} s")
            try:
                tick = self._ticks.get(timeout=0.1)
            except queue.Empty:
                continue
            t_last = time.monotonic()
            if tick.kind == Kind.ABORT:
                return self._quit(f"the world aborted the run: {tick.reason}")
            if tick.kind == Kind.START:
                if not started:
                    self._cpu0, self._wall0 = time.process_time(), time.perf_counter()
                self._start(tick)
                started = True
            elif tick.kind == Kind.STEP and started:
                if self.mode == "realtime" and time.time() > tick.deadline:
                    # The world has held our command already, but the car still steps:
                    # its clocks (the leader's virtual point, filters, link monitor) move
                    # one T_s per step, and a skipped step would leave them behind.
                    self.late_ticks += 1
                self._step(tick)
            elif tick.kind == Kind.END:
                if started:
                    self._apply(tick.k, tick.expect)
                    self._report.put(encode_report(Kind.FINAL, self.id, self.nonce, tick.k,
                                                   time.time(), final=self._final()))
                return 0

    def _quit(self, why: str) -> int:
        print(f"platoonmpc car {self.id}: {why}; exiting", file=self.log, flush=True)
        return 1

    # ------------------------------------------------------------------ callbacks
    def _on_tick(self, sample) -> None:
        try:
            tick = decode(sample.payload.to_bytes())
        except WireError:
            self.malformed += 1
            return
        if tick.kind in (Kind.START, Kind.STEP, Kind.END, Kind.ABORT) and tick.car == self.id:
            self._ticks.put(tick)

    def _on_v2v(self, sample) -> None:
        t_recv = time.time()
        try:
            env = decode(sample.payload.to_bytes())
        except WireError:
            self.malformed += 1
            return
        if env.kind != Kind.V2V:
            self.malformed += 1
            return
        with self._v2v_new:
            self.latency_ms.append(1e3 * (t_recv - env.wall))
            self._v2v.append((env.k, env.car, env.body))
            self._v2v_new.notify_all()

    def _on_car(self, sample) -> None:
        import zenoh

        car = self.keys.car_of(sample.key_expr)
        if car is not None:
            if sample.kind == zenoh.SampleKind.PUT:
                self._present.add(car)
            else:
                self._present.discard(car)

    def _on_world(self, sample) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.DELETE:
            self._world_gone.set()

    # ------------------------------------------------------------------ the car
    def _start(self, tick) -> None:
        self._reference(tick)
        if tick.positions:
            positions(self.channel, tick.t - self.Ts, list(tick.positions.values()),
                      list(tick.positions))
        if tick.k > 0:
            # Rejoining: continue the sequence numbers past the previous incarnation's
            # (one broadcast a step, seq k at step k − 1), which the receivers still hold
            # as their newest. Car has no public setter for it yet (docs/network.md).
            self.car._seq = max(self.car._seq, tick.k)
        msg = self.car.start(tick.t, tick.state, s0=tick.s0)
        self._v2v_pub.put(encode_v2v(self.id, self.nonce, tick.k - 1, time.time(), msg))
        self._report.put(encode_report(Kind.READY, self.id, self.nonce, tick.k, time.time()))

    def _step(self, tick) -> None:
        self._reference(tick)
        self._apply(tick.k, tick.expect)
        inbox = self.channel.receive(tick.t, self.id)
        if tick.positions:
            positions(self.channel, tick.t, list(tick.positions.values()), list(tick.positions))
        if self.car.estimator is not None and tick.measurement is not None:
            # Car has no public accessor of its applied command yet (as for _seq above)
            catch_up(self.car.estimator, self.car._u_applied, tick.measurement.t)
        out = self.car.step(tick.t, tick.state, inbox, tick.radar, tick.measurement)
        if out.message is not None:
            self._v2v_pub.put(encode_v2v(self.id, self.nonce, tick.k, time.time(), out.message))
        self._report.put(encode_step(self.id, self.nonce, tick.k, time.time(),
                                     StepRecord.of(out)))
        self.steps += 1

    def _reference(self, tick) -> None:
        """The upper layer's lane change, once, as the world announces it."""
        if tick.lane_change_s is not None and self._lane_change_s is None:
            self._lane_change_s = tick.lane_change_s
            self.car.set_reference(lane_change_reference(self.run, self.road,
                                                         tick.lane_change_s))

    def _apply(self, k: int, expect) -> None:
        """Hand the channel model the messages of steps before ``k`` (in step, then sender
        order, as the in-process loop sends them); lockstep: first wait for those of step
        k − 1 from ``expect``."""
        deadline = time.monotonic() + self.wait_s
        with self._v2v_new:
            while True:
                have = {j for kk, j, _ in self._v2v if kk == k - 1}
                missing = set(expect) - have
                if not missing:
                    break
                left = deadline - time.monotonic()
                if left <= 0 or self._world_gone.is_set():
                    raise NetError(f"car {self.id}: no step {k - 1} message from car(s) "
                                   f"{sorted(missing)} within {self.wait_s:g} s")
                self._v2v_new.wait(min(left, 0.1))
            due = sorted((m for m in self._v2v if m[0] < k), key=lambda m: (m[0], m[1]))
            self._v2v = [m for m in self._v2v if m[0] >= k]
        for kk, j, payload in due:
            t_send = kk * self.Ts
            if t_send < self._last_t_send.get(j, -math.inf):
                self.stale_v2v += 1  # an older incarnation's message after a newer one's
                continue
            self._last_t_send[j] = t_send
            self.channel.send(t_send, j, (self.id,), payload)

    def _final(self) -> dict:
        car = self.car
        counters = dict(car.controller.counters, messages_received=car.messages_received,
                        messages_rejected=car.messages_rejected,
                        broadcasts_skipped=car.broadcasts_skipped)
        return _jsonable({
            "counters": counters, "rejected": dict(car.checker.rejected),
            "transitions": [tr.as_dict() for tr in car.supervisor.transitions],
            "channel": self.channel.stats() if hasattr(self.channel, "stats") else {},
            "latency_ms": [round(v, 4) for v in self.latency_ms],
            "steps": self.steps, "late_ticks": self.late_ticks, "stale_v2v": self.stale_v2v,
            "malformed": self.malformed, "pid": os.getpid(),
            "cpu_s": time.process_time() - self._cpu0,
            "wall_s": time.perf_counter() - self._wall0})


def _jsonable(obj):
    """NumPy scalars and containers as plain JSON values."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "item"):
        return obj.item()
    return obj
