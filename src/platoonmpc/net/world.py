"""The world process: the clock, the plants and the true scene of a networked run.

It runs the same :class:`~platoonmpc.sim.simulator.World` as the in-process loop (plants,
sensors, radars on the true scene, the lane change, the log) and meets the cars only
through Zenoh (:mod:`.keys`, :mod:`.wire`):

1. wait for every car's HELLO (a process up, its controller built, the same
   configuration: HELLO carries a digest of it), send each a START at step 0 with its
   true state and wait for every READY (its first plan is out);
2. each step k: observe (true states, radar returns, sensor readings), send every car its
   STEP tick (its own state or reading, its radar return; lockstep: the senders whose
   step k − 1 broadcast it must apply first), collect the step records, advance the
   plants and log (:meth:`World.advance`: a car without a record holds its last command);
3. END: collect every live car's FINAL (counters, transitions, its channel's statistics,
   the V2V latencies it measured) and return the run as a :class:`SimResult`.

Clocks. *lockstep*: step k + 1 starts when every record of step k is in; a car that does
not answer within ``step_s``, or that leaves, aborts the run (ABORT to all, then
:class:`NetError`). *realtime*: tick k is sent at ``t0 + k T_s`` on the wall clock and
step k's deadline is ``t0 + (k + 1) T_s``; a live car whose record was not sent by then
(its stamp) holds its last command and counts a deadline miss; a car without a record for more than
:data:`SILENT_S` brakes (:meth:`World.held`). A car process that goes away (its liveliness
token) is absent; a process that comes back with the same id (a new HELLO) is started
again at the next tick from its car's true state.
"""

from __future__ import annotations

import queue
import sys
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..comm.channel import combine_stats
from ..interrupt import step_boundary
from ..sim.scenario import RunConfig
from ..sim.simulator import SimResult, World
from ..vehicle.params import VehicleParams
from .car_process import MODES, NetError
from .keys import Keys, config_digest
from .session import open_session, publisher
from .wire import Kind, Report, WireError, decode, encode_tick

__all__ = ["RemoteCar", "WorldProcess"]

GONE_S = 2.0
"""Lockstep: how long a car process may be gone before the run fails [s]."""
SILENT_S = 0.5
"""Real time: a car without a record for longer than this [s] brakes (its last steering
held, the controller's own braking fallback law): its computer is gone, and a car that
held its last throttle and steering for seconds would leave the lane and, restarted off
it, spin (measured)."""


@dataclass(frozen=True)
class Rejections:
    """A remote car's plausibility rejections by reason (``PlausibilityChecker.rejected``)."""

    rejected: Counter = field(default_factory=Counter)


@dataclass(frozen=True)
class RemoteCar:
    """What the world knows of a car process at the end: its id, nominal parameters,
    control period and what it reported (``SimResult.cars`` of a networked run)."""

    id: int
    params: VehicleParams
    Ts: float
    checker: Rejections = field(default_factory=Rejections)


class WorldProcess:
    """The world of a networked run (see the module notes).

    Parameters
    ----------
    run : RunConfig
    run_id : str
    mode : {"lockstep", "realtime"}
    listen, connect : list of str
        Zenoh endpoints (:func:`.session.open_session`).
    join_s : float
        How long to wait for every car's HELLO and READY [s] (the processes start, import
        and build their controllers meanwhile).
    step_s : float
        Lockstep: how long to wait for a step's records [s].
    final_s : float
        How long to wait for the FINAL reports [s].
    progress : callable, optional
        ``progress(steps_done, steps)`` after every step.
    """

    def __init__(self, run: RunConfig, *, run_id: str, mode: str, listen=(), connect=(),
                 join_s: float = 180.0, step_s: float = 60.0, final_s: float = 30.0,
                 progress=None, log=sys.stderr):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.run, self.mode, self.keys = run, mode, Keys(run_id)
        self.listen, self.connect = list(listen), list(connect)
        self.join_s, self.step_s, self.final_s = join_s, step_s, final_s
        self.progress, self.log = progress, log
        self.digest = config_digest(run)
        self._inbox: queue.Queue = queue.Queue()

    # ------------------------------------------------------------------ entry
    def serve(self, on_open=None) -> tuple[SimResult, dict]:
        """Run the scenario with its car processes; the result and the network figures
        (:meth:`net_metrics`). ``on_open()`` is called once the world's session listens
        (to start the car processes)."""
        horizon = self.run.controller.gp.enabled
        self.world = World(self.run, horizon_logs=horizon)
        n = self.n = self.world.n
        self.nonce = [0] * n
        self.alive = [False] * n
        self.gone_since: list[float | None] = [None] * n
        self.ready: set[int] = set()
        self.records: dict[int, dict] = {}
        self.finals: dict[int, dict] = {}
        self.to_start: set[int] = set()
        self.misses, self.absent = [0] * n, [0] * n
        self.silent, self.braked = [0] * n, [0] * n  # steps without a record: in a row, braked
        self.missed_at: list[tuple[int, int]] = []  # (step, car), the first 100
        self.tick_lag_ms: list[float] = []
        self._deadline = 0.0
        self.late_records = self.malformed = 0
        self.events: list[dict] = []
        self.running = self.interrupted = False
        self._warned: set[int] = set()
        session = open_session(listen=self.listen, connect=self.connect)
        try:
            if on_open is not None:
                on_open()
            return self._serve(session)
        finally:
            session.close()

    def _serve(self, s) -> tuple[SimResult, dict]:
        keys, world, n = self.keys, self.world, self.n
        self._subs = [s.declare_subscriber(keys.report("*"), self._on_report),
                      s.liveliness().declare_subscriber(keys.car_alive("*"), self._on_alive,
                                                        history=True)]
        self._pubs = [publisher(s, keys.tick(i)) for i in range(n)]
        self._token = s.liveliness().declare_token(keys.world_alive)
        try:
            self._pump_until(lambda: all(self.nonce), self.join_s,
                             lambda: f"car(s) {[i for i in range(n) if not self.nonce[i]]} "
                             "did not say HELLO")
            states = world.states()
            for i in range(n):
                self._send(Kind.START, i, 0, states, start=True, s0=world.start_s(i))
            self.to_start.clear()
            self._pump_until(lambda: len(self.ready) == n, self.join_s,
                             lambda: f"car(s) {sorted(set(range(n)) - self.ready)} did not "
                             "get READY")
            broadcast = [True] * n  # the start plans
            self.running = True
            t_wall, t_cpu = time.perf_counter(), time.process_time()
            self.t0 = time.time() + 0.05
            with step_boundary() as stop:
                for k in range(world.steps):
                    if stop():  # Ctrl-C: end the run here, with the steps done
                        self.interrupted = True
                        break
                    broadcast = self._step(k, broadcast)
                    if self.progress is not None:
                        self.progress(world.done, world.steps)
                    if self._at_end:
                        break
                self.interrupted = self.interrupted or stop()  # Ctrl-C in the last step
            wall, cpu = time.perf_counter() - t_wall, time.process_time() - t_cpu
            self.running = False
            live = [i for i in range(n) if self.alive[i]]
            for i in range(n):
                expect = self._expect(i, broadcast) if self.mode == "lockstep" else ()
                self._pubs[i].put(encode_tick(Kind.END, i, world.done, world.done * world.Ts,
                                              time.time(), 0.0, expect=expect))
            self._pump_until(lambda: all(i in self.finals for i in live), self.final_s,
                             lambda: f"car(s) {[i for i in live if i not in self.finals]} "
                             "sent no FINAL",
                             fatal=self.mode == "lockstep" and not self.interrupted)
        except NetError as err:
            self._abort(str(err))
            raise
        return self._result(wall, cpu), self.net_metrics()

    # ------------------------------------------------------------------ one step
    def _step(self, k: int, broadcast: list[bool]) -> list[bool]:
        world, Ts = self.world, self.world.Ts
        world.lane_change(k)
        states, returns, meas = world.observe(k)
        realtime = self.mode == "realtime"
        if realtime:
            self._pump_until(lambda: False, max(self.t0 + k * Ts - time.time(), 0.0))
        deadline = self.t0 + (k + 1) * Ts if realtime else 0.0
        if realtime:  # how late the world itself is with this tick (a busy machine)
            self.tick_lag_ms.append(1e3 * (time.time() - self.t0 - k * Ts))
        stepped = []
        for i in range(self.n):
            if i in self.to_start:  # a process back with the same id: start it here
                self._send(Kind.START, i, k, states, start=True)
                self.to_start.discard(i)
                continue
            self._send(Kind.STEP, i, k, states, measurement=meas[i], radar=returns[i],
                       deadline=deadline, expect=() if realtime else self._expect(i, broadcast))
            stepped.append(i)
        got = self.records.setdefault(k, {})
        self._deadline = deadline
        if realtime:
            self._pump_until(lambda: False, max(deadline - time.time(), 0.0))
            self._drain()  # what came in while this process waited for the CPU
        else:
            self._pump_until(lambda: len(got) == self.n, self.step_s,
                             lambda: f"no record of step {k} from car(s) "
                             f"{[i for i in range(self.n) if i not in got]}")
        recs = [got.get(i) for i in range(self.n)]
        for i in range(self.n):
            if recs[i] is not None:
                self.silent[i] = 0
                continue
            if i in stepped and self.alive[i]:
                self.misses[i] += 1
                if len(self.missed_at) < 100:
                    self.missed_at.append((k, i))
            else:
                self.absent[i] += 1
            self.silent[i] += 1
            if self.silent[i] * Ts > SILENT_S + 1e-9:  # its computer is gone: it brakes
                recs[i] = world.held(i, k, brake=True)
                self.braked[i] += 1
        del self.records[k]
        self._at_end = world.advance(k, recs)
        return [r is not None and r.broadcast for r in recs]

    def _expect(self, i: int, broadcast: list[bool]) -> tuple[int, ...]:
        return tuple(j for j in self.world.graph.senders_of(i) if broadcast[j])

    def _send(self, kind: Kind, i: int, k: int, states, *, start: bool = False,
              measurement=None, radar=None, deadline: float = 0.0, expect=(),
              s0: float | None = None) -> None:
        world, sc = self.world, self.run.scenario
        graph = world.graph
        pos = None
        if sc.v2v.distance is not None:  # the channel model at the receiver needs them
            pos = {j: (float(states[j][0]), float(states[j][1]))
                   for j in (*graph.senders_of(i), i)}
        ideal = sc.sensing is None
        self._pubs[i].put(encode_tick(
            kind, i, k, k * world.Ts, time.time(), deadline,
            state=states[i] if start or ideal else None,
            measurement=None if start else measurement, radar=radar,
            lane_change_s=world.lane_change_s, s0=s0, expect=expect, positions=pos))

    def _abort(self, reason: str) -> None:
        for i, pub in enumerate(getattr(self, "_pubs", ())):
            pub.put(encode_tick(Kind.ABORT, i, self.world.done, 0.0, time.time(), 0.0,
                                reason=reason))

    # ------------------------------------------------------------------ inbox
    def _on_report(self, sample) -> None:
        try:
            rep = decode(sample.payload.to_bytes())
        except WireError:
            self.malformed += 1
            return
        if isinstance(rep, Report):
            self._inbox.put(rep)

    def _on_alive(self, sample) -> None:
        import zenoh

        car = self.keys.car_of(sample.key_expr)
        if car is not None:
            self._inbox.put(("alive", car, sample.kind == zenoh.SampleKind.PUT))

    def _pump_until(self, done, timeout_s: float, why=None, fatal: bool = True) -> None:
        """Handle reports until ``done()`` or ``timeout_s`` [s] passed; on timeout, with a
        ``why``, raise :class:`NetError` (or, not ``fatal``, print it)."""
        end = time.monotonic() + timeout_s
        while not done():
            if self.running and self.mode == "lockstep":
                self._check_gone()
            left = end - time.monotonic()
            if left <= 0:
                if why is None:
                    return
                if fatal:
                    raise NetError(f"{why} within {timeout_s:g} s")
                print(f"platoonmpc world: {why} within {timeout_s:g} s", file=self.log,
                      flush=True)
                return
            try:
                item = self._inbox.get(timeout=min(left, 0.05))
            except queue.Empty:
                continue
            self._handle(item)

    def _drain(self) -> None:
        """Handle the reports already received, without waiting."""
        while True:
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return
            self._handle(item)

    def _check_gone(self) -> None:
        """Lockstep cannot go on without a car: a process gone for ``GONE_S`` fails the run
        (a grace period, as a liveliness token may be withdrawn and declared again while
        the peers' links settle)."""
        now = time.monotonic()
        for i, since in enumerate(self.gone_since):
            if since is not None and now - since > GONE_S:
                t = self.world.done * self.world.Ts
                raise NetError(f"car {i}'s process went away (t = {t:.1f} s); a lockstep run "
                               "cannot go on without it")

    def _handle(self, item) -> None:
        t = self.world.done * self.world.Ts
        if not isinstance(item, Report):  # ("alive", car, up)
            _, i, up = item
            if not 0 <= i < self.n or self.alive[i] == up:
                return
            self.alive[i] = up
            self.gone_since[i] = None if up else time.monotonic()
            self.events.append({"t": round(t, 6), "car": i, "event": "up" if up else "gone"})
            return
        i = item.car
        if not 0 <= i < self.n:
            return
        if item.kind == Kind.HELLO:
            if item.digest != self.digest:
                if i not in self._warned:
                    self._warned.add(i)
                    print(f"platoonmpc world: car {i} runs another configuration (its "
                          "scenario or overrides differ); ignored", file=self.log, flush=True)
                return
            if item.nonce != self.nonce[i]:
                if self.running and self.mode == "lockstep":
                    raise NetError(f"car {i} restarted during a lockstep run")
                if self.nonce[i]:
                    self.events.append({"t": round(t, 6), "car": i, "event": "rejoined"})
                self.nonce[i] = item.nonce
                if self.running:
                    self.to_start.add(i)
            return
        if item.nonce != self.nonce[i]:
            return  # a previous incarnation's
        if item.kind == Kind.READY:
            self.ready.add(i)
        elif item.kind == Kind.RECORD:
            # on time: sent by the deadline (the car's stamp, the same host clock)
            if item.k in self.records and (self.mode == "lockstep" or
                                           item.wall <= self._deadline):
                self.records[item.k][i] = item.record
            else:
                self.late_records += 1
        elif item.kind == Kind.FINAL:
            self.finals[i] = item.final

    # ------------------------------------------------------------------ the end
    def _result(self, wall: float, cpu: float) -> SimResult:
        world = self.world
        base = {"messages_received": 0, "messages_rejected": 0, "broadcasts_skipped": 0}
        cars, counters, transitions, stats = [], [], [], []
        for i in range(self.n):
            fin = self.finals.get(i, {})
            cars.append(RemoteCar(i, world.vehicles[i], world.Ts,
                                  Rejections(Counter(fin.get("rejected", {})))))
            counters.append(dict(base, **fin.get("counters", {})))
            transitions += fin.get("transitions", [])
            stats.append(fin.get("channel", {}))
        transitions.sort(key=lambda d: (d["t"], d["car"]))
        return world.result(cars, counters, transitions, combine_stats(stats), wall, cpu,
                            self.interrupted)

    def net_metrics(self) -> dict:
        """``deadline_misses`` (live cars' records not in by their deadline),
        ``v2v_latency_ms_median`` / ``_p99`` (Zenoh transport, send stamp to the
        receiver's callback, pooled over the receivers that reported) and ``net``:
        per car misses, absent steps, CPU per car process (loop CPU / loop wall), the
        processes' comings and goings."""
        lat = np.concatenate([np.asarray(f.get("latency_ms", []), float)
                              for f in self.finals.values()] or [np.zeros(0)])
        cpu = [None] * self.n
        for i, f in self.finals.items():
            if f.get("wall_s"):
                cpu[i] = f["cpu_s"] / f["wall_s"]
        return {
            "deadline_misses": int(sum(self.misses)),
            "v2v_latency_ms_median": _pct(lat, 50),
            "v2v_latency_ms_p99": _pct(lat, 99),
            "net": {"mode": self.mode, "deadline_misses_per_car": list(self.misses),
                    "steps_absent_per_car": list(self.absent),
                    "steps_braked_per_car": list(self.braked),
                    "missed": [{"k": k, "car": i} for k, i in self.missed_at],
                    "cpu_per_car_process": cpu,
                    "late_ticks_per_car": [self.finals.get(i, {}).get("late_ticks")
                                           for i in range(self.n)],
                    "late_records": self.late_records, "v2v_samples": int(lat.size),
                    "tick_lag_ms_median": _pct(self.tick_lag_ms, 50),
                    "tick_lag_ms_p99": _pct(self.tick_lag_ms, 99),
                    "tick_lag_ms_max": _pct(self.tick_lag_ms, 100),
                    "cars_without_final": [i for i in range(self.n) if i not in self.finals],
                    "events": self.events}}


def _pct(values, q: float) -> float | None:
    values = np.asarray(values, float)
    return float(np.percentile(values, q)) if values.size else None
