"""The one closed-loop simulator: N cars (N = 1 is a single car) on their plants.

The world owns what no car may know: every plant (the true states), the V2V channel,
the clock and the log. One step k at t_k = k T_s (PLATOON-DESIGN.md, "Time"):

1. every car i takes its measured state and the messages the channel delivered to it,
   computes its command and broadcasts its plan (:meth:`platoonmpc.platoon.car.Car.step`);
2. the messages go into the channel; at best they reach their receivers for step k + 1;
3. every plant advances from t_k to t_{k+1} under its car's command.

So a car at step k sees messages of step k − 1 or older, never of step k: the order in
which the cars are computed cannot change the result (``order`` permutes it to show
this), and a networked lockstep run can reproduce this one exactly.

The pieces are shared with the networked mode (:mod:`platoonmpc.net`), so there is one
loop's logic: :class:`World` (plants, sensors, radars on the true scene, lane change,
log), :func:`build_car` (one car as an agent) and :class:`StepRecord` (what the world
needs of a car step: its command and its side of the log row).
"""

from __future__ import annotations

import gc
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from tqdm import tqdm

from ..codegen import compiled_extension
from ..comm.channel import Channel, make_channel
from ..errors import ConfigError
from ..mpc.controller import MpccController
from ..mpc.condensed import share_lockstep_buffers
from ..mpc.horizon import LOCKSTEP_GROUP, run_lockstep
from ..mpc.nmpc import NmpcController
from ..estimation.radar import Radar, scene_returns
from ..estimation.sensors import Sensors
from ..estimation.state import StateEstimator
from ..interrupt import Interrupted, step_boundary
from ..threads import blas_threads
from ..platoon.car import Car, Spoof
from ..platoon.graph import GraphConfig, make_graph
from ..road.files import load_road
from ..vehicle.params import PAPER_CAR
from ..vehicle.plant_params import PlantParams
from .plants import make_plant
from .scenario import RunConfig

SERIES = ("t", "X", "Y", "phi", "vx", "vy", "omega", "D", "delta", "v_theta", "s", "e_c", "e_l",
          "s_ref", "v_ref", "slack_max", "qp_status", "fallback", "qp_iter", "qp_ms",
          "qp_solver_ms", "build_ms",
          "step_ms", "gp_ms", "tight_lane_max_m", "tight_gap_max_m", "s_front", "sigma_front",
          "heard", "regime", "gap_ref", "est_err_pos_m", "est_err_psi_rad", "est_err_vx_mps", "est_ms")
TIMING_KEYS = ("qp_iter", "qp_ms", "qp_solver_ms", "build_ms", "step_ms", "gp_ms")
"""The controller timings a log row keeps (``StepResult.timings``)."""
_FALLBACK = {"": 0, "shifted": 1, "brake": 2}

__all__ = ["SERIES", "SimResult", "StepRecord", "World", "build_car", "build_road", "simulate",
           "make_plant", "make_controller"]


def make_controller(params, cfg):
    """The controller ``cfg.kind`` selects: ``rti`` (:class:`MpccController`, QPs) or
    ``nmpc`` (:class:`~platoonmpc.mpc.nmpc.NmpcController`, NLP to convergence)."""
    return NmpcController(params, cfg) if cfg.kind == "nmpc" else MpccController(params, cfg)


@dataclass
class SimResult:
    """A finished run.

    Attributes
    ----------
    logs : list of dict
        One per car (0 = leader): the ``SERIES`` arrays over the steps run.
    counters : list of dict
        Each car's controller counters, with ``messages_received`` / ``messages_rejected``.
    cars : list of Car
        The agents (their controllers, parameters); from a networked run, their summaries
        (:class:`platoonmpc.net.world.RemoteCar`: ``id``, ``params``, ``Ts``,
        ``checker.rejected``).
    reference : Centerline
        The common reference at the end (the lane-change path after a lane change).
    wall_s, cpu_s : float
        Wall and process CPU time of the loop (plants, cars, channel, logging) [s]; on a
        busy machine the wall time includes the time other processes had the core.
    lane_change_s : float or None
        Progress where the lane-change manoeuvre started [m].
    interrupted : bool
        The loop was stopped on request (:mod:`platoonmpc.interrupt`) before its end.
    """

    logs: list[dict]
    counters: list[dict]
    cars: list[Car]
    reference: object
    wall_s: float
    cpu_s: float = 0.0
    lane_change_s: float | None = None
    interrupted: bool = False
    horizon_logs: list[dict] = field(default_factory=list)
    transitions: list[dict] = field(default_factory=list)
    channel_stats: dict = field(default_factory=dict)

    @property
    def sim_s(self) -> float:
        """Simulated time [s]."""
        return float(self.logs[0]["t"].size * self.cars[0].Ts)


def build_road(run: RunConfig):
    """The road, the lane's reference path and the V2V graph of a run.

    Raises
    ------
    ConfigError
        The platoon does not fit on the lane (checked before any controller is built).
    """
    sc = run.scenario
    n = sc.n_cars
    road = load_road(sc.road)
    ref = road.lane_reference(sc.lane)
    pl = sc.platoon
    graph = make_graph(pl.graph if pl is not None else GraphConfig(), n)
    gap = pl.start_gap if pl is not None else 0.0
    front = sc.s_start + (n - 1) * gap
    if front >= ref.length - sc.s_end_margin:
        raise ConfigError(f"scenario.platoon.cars: {n} cars {gap:g} m apart from s_start = "
                          f"{sc.s_start:g} m put the leader at {front:.0f} m, beyond the end "
                          f"of lane {sc.lane} ({ref.length - sc.s_end_margin:.0f} m usable)")
    return road, ref, graph


def vehicle_of(run: RunConfig, i: int):
    """Car ``i``'s nominal parameters (its body size, its controller's model)."""
    pl = run.scenario.platoon
    return pl.car(i).vehicle if pl is not None else PAPER_CAR


def build_car(run: RunConfig, i: int, ref, graph, controller=None) -> Car:
    """Car ``i`` as an agent: its controller (``controller`` or :func:`make_controller`),
    its estimator (with sensing), supervisor and filters, on the reference ``ref``."""
    sc, cfg = run.scenario, run.controller
    pl = sc.platoon
    spec = pl.car(i) if pl is not None else None
    vehicle = vehicle_of(run, i)
    cfg_i = cfg if spec is None or spec.gp_model is None else cfg.replace(
        gp={"model": spec.gp_model})
    ctrl = controller if controller is not None else make_controller(vehicle, cfg_i)
    estimator = None if sc.sensing is None else StateEstimator(vehicle, cfg.Ts,
                                                                 sensor_cfg=sc.sensing)
    opts = {} if pl is None else dict(
        tail_speed_std_mps=pl.tail_speed_std_mps, supervisor=pl.supervisor,
        plausibility=pl.plausibility, predecessor_filter=pl.predecessor_filter,
        radar=pl.radar, spoof=None if spec.spoof is None else Spoof(spec.spoof.t_s,
                                                                      spec.spoof.ahead_m))
    return Car(i, vehicle, ctrl, ref, weights=graph.W[i], predecessor=graph.predecessor(i),
               d0=pl.d0_m if pl is not None else 0.0, profile=sc.speed if i == 0 else None,
               estimator=estimator, **opts)


def _plant(run: RunConfig, i: int, disturbance):
    sc, pl = run.scenario, run.scenario.platoon
    spec = pl.car(i) if pl is not None else None
    seed = sc.seed if i == 0 else np.random.default_rng([sc.seed, i])
    pp = spec.plant if spec is not None else None
    if pl is not None and pl.spread is not None:  # this car's own draw
        pp = pl.spread.apply(pp or PlantParams(), np.random.default_rng([sc.seed, i, 31]))
    return make_plant(sc.plant, seed, pp, vehicle_of(run, i), disturbance, car=i)


def _setup(run: RunConfig, controllers, plants, horizon_logs: bool = False):
    """The road, the cars and their plants at the start (the pieces :func:`simulate` runs)."""
    world, cars = _build(run, controllers, plants, horizon_logs)
    return world.road, world.ref, world.graph, cars, world.plants


def _build(run: RunConfig, controllers, plants, horizon_logs: bool):
    world = World(run, plants, horizon_logs=horizon_logs)
    if controllers is not None and len(controllers) != world.n:
        raise ValueError(f"controllers: expected {world.n}, got {len(controllers)}")
    cars = [build_car(run, i, world.ref, world.graph,
                      None if controllers is None else controllers[i]) for i in range(world.n)]
    return world, cars


def simulate(run: RunConfig, *, progress: bool = True, controllers=None, plants=None,
             channel: Channel | None = None, order=None, horizon_logs: bool = False) -> SimResult:
    """Run a scenario (one car or a platoon) in closed loop on the plants.

    The controllers are built and stepped with the process's BLAS libraries limited to
    ``run.controller.blas_threads`` threads (:func:`platoonmpc.threads.blas_threads`),
    restored when the loop ends.

    Parameters
    ----------
    run : RunConfig
    progress : bool or callable
        Show a progress bar; a callable is called as ``progress(steps_done, steps)``
        after every step instead.
    controllers, plants : list, optional
        One per car, replacing :func:`make_controller` / :func:`make_plant` (an
        instrumented controller, a third-party plant: anything with the Plant protocol).
    channel : Channel, optional
        The V2V channel (default :class:`~platoonmpc.comm.channel.IdealChannel`).
    order : sequence of int, optional
        The order in which the cars are computed within a step (default 0 … n−1); the
        result does not depend on it.
    horizon_logs : bool
        With the GP on, keep each car's per-step lane and gap margins over the horizon.

    Raises
    ------
    Interrupted
        A stop was requested (Ctrl-C under :func:`platoonmpc.interrupt.graceful_sigint`):
        the loop ended before a step; the exception carries this result of the steps done
        (``interrupted`` True), or None if none was.
    """
    with blas_threads(run.controller.blas_threads):
        return _simulate(run, progress=progress, controllers=controllers, plants=plants,
                         channel=channel, order=order, horizon_logs=horizon_logs)


def _simulate(run: RunConfig, *, progress, controllers, plants, channel, order,
              horizon_logs) -> SimResult:
    world, cars = _build(run, controllers, plants, horizon_logs)
    n, Ts = world.n, world.Ts
    order = list(range(n)) if order is None else [int(i) for i in order]
    if sorted(order) != list(range(n)):
        raise ValueError(f"order must be a permutation of 0..{n - 1}, got {order}")
    # cars in the same place of their lockstep groups share their QP arrays (the loop
    # below runs one group's phases to their end before the next group's); only the
    # controllers built here: a caller's own would go on sharing after the run, and two
    # of them then stepped at once (in threads) would build into the same arrays
    if controllers is None:
        share_lockstep_buffers([cars[i].controller for i in order], LOCKSTEP_GROUP)
    channel = channel if channel is not None else make_channel(run.scenario.v2v, run.scenario.seed)
    graph = world.graph
    positions(channel, -Ts, world.states())
    for i, car in enumerate(cars):  # the plans exchanged one period before the start
        channel.send(-Ts, i, graph.receivers_of(i), car.start(0.0, world.states()[i],
                                                              s0=world.start_s(i)))
    stopped = False
    bar = tqdm(total=world.steps, desc=run.scenario.name, unit="step", leave=False,
               disable=callable(progress) or not progress)
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    with step_boundary() as stop, _long_lived():
        for k in range(world.steps):
            if stop():
                stopped = True
                break
            t = k * Ts
            ref = world.lane_change(k)
            if ref is not None:
                for car in cars:
                    car.set_reference(ref)  # the upper layer's new path, for every car at once
            states, returns, meas = world.observe(k)
            inboxes = [channel.receive(t, i) for i in range(n)]
            positions(channel, t, states)
            outs = [None] * n
            # Car.step phase by phase over all cars (the same results: the cars do not
            # interact within a step), each phase's code and data warm for the next car
            for i in order:
                cars[i].estimate(meas[i])
            prepared = [None] * n
            for i in order:
                prepared[i] = cars[i].prepare(t, states[i], inboxes[i], returns[i])
            # the controllers' own phases too, a few cars at a time (mpc.horizon notes)
            for i, out in zip(order, run_lockstep([cars[i].act_phases(prepared[i])
                                                   for i in order], LOCKSTEP_GROUP)):
                outs[i] = out
            for i in range(n):
                if outs[i].message is not None:
                    channel.send(t, i, graph.receivers_of(i), outs[i].message)
            at_end = world.advance(k, [StepRecord.of(o) for o in outs])
            bar.update()
            if callable(progress):
                progress(world.done, world.steps)
            if at_end:
                break
        stopped = stopped or stop()  # a Ctrl-C during the last step: the whole run, stopped
    wall, cpu = time.perf_counter() - t_wall, time.process_time() - t_cpu
    bar.close()
    counters = [dict(c.controller.counters, messages_received=c.messages_received,
                     messages_rejected=c.messages_rejected,
                     broadcasts_skipped=c.broadcasts_skipped) for c in cars]
    transitions = sorted((tr.as_dict() for c in cars for tr in c.supervisor.transitions),
                         key=lambda d: (d["t"], d["car"]))
    stats = channel.stats() if hasattr(channel, "stats") else {}
    result = world.result(cars, counters, transitions, stats, wall, cpu, stopped)
    if stopped:
        raise Interrupted(result if world.done else None)
    return result


@contextmanager
def _long_lived():
    """The objects that exist now (the cars, controllers, plants, log tables) left out of
    the garbage collector's full collections while the loop runs (:func:`gc.freeze`; put
    back when it ends, unless the process had frozen objects of its own before: the
    collector cannot unfreeze only ours, so they then stay frozen with them). A full collection
    visits every object it tracks: with 100 cars that cost ≈ 15 µs per car and step
    (sampled), ≈ 2.5 % of the loop and growing with the platoon, for objects that live
    as long as the run. Nothing else changes: they are never garbage while it runs."""
    frozen = gc.get_freeze_count()
    gc.freeze()
    try:
        yield
    finally:
        if not frozen:
            gc.unfreeze()


class StepRecord(NamedTuple):
    """What the world needs of one car step (:class:`~platoonmpc.platoon.car.CarStep`):
    the command for the plant and the car's side of its log row, as plain numbers (the
    networked mode sends it as bytes, :mod:`platoonmpc.net.wire`).

    ``u`` is ``[D, δ, v_θ]``; ``timings`` holds :data:`TIMING_KEYS`; ``x_hat`` the state
    estimate (None with ideal sensing); ``lane_margin`` / ``gap_margin`` the GP margins
    over the horizon (None with the GP off); ``broadcast`` whether a message was sent.
    """

    command: np.ndarray
    u: np.ndarray
    s0: float
    e_c: float
    e_l: float
    s_ref: float
    v_ref: float
    slack_max: float
    qp_status: int
    fallback: int
    tight_lane_max_m: float
    tight_gap_max_m: float
    front_s: float
    front_sigma: float
    heard: int
    regime: int
    gap: float
    est_ms: float
    timings: dict
    x_hat: np.ndarray | None = None
    lane_margin: np.ndarray | None = None
    gap_margin: np.ndarray | None = None
    broadcast: bool = True

    @classmethod
    def of(cls, out) -> "StepRecord":
        """The record of a car step."""
        res = out.result
        gp_on = res.lane_margin is not None
        tm = res.timings
        # the fields in their order, positionally (keywords cost ~1 of ~2 µs per car step)
        return cls._make((
            np.asarray(out.command, float), np.asarray(res.u, float),  # command, u
            res.s0, res.e_c, res.e_l, out.s_ref, out.v_ref, res.slack_max,
            int(res.qp_status), _FALLBACK[res.fallback],  # qp_status, fallback
            float(res.lane_margin.max()) if gp_on else 0.0,  # tight_lane_max_m
            float(res.gap_margin.max()) if gp_on else 0.0,  # tight_gap_max_m
            out.front_s, out.front_sigma, out.neighbours_heard, int(out.regime),  # .. regime
            out.gap, out.est_ms, {k: tm[k] for k in TIMING_KEYS},  # gap, est_ms, timings
            out.x_hat, res.lane_margin, res.gap_margin, out.message is not None))


class World:
    """The world's side of the loop: the plants, the sensors and radars on the true scene,
    the lane change of the upper layer and the log (everything but the cars and the
    channel). The in-process loop and the networked world process
    (:mod:`platoonmpc.net.world`) both run it.

    Parameters
    ----------
    run : RunConfig
    plants : list, optional
        One per car, replacing the scenario's (anything with the Plant protocol).
    horizon_logs : bool
        Keep each car's GP margins over the horizon.
    """

    def __init__(self, run: RunConfig, plants=None, *, horizon_logs: bool = False):
        self.run = run
        sc, pl = run.scenario, run.scenario.platoon
        self.road, self.ref, self.graph = build_road(run)
        n = self.n = sc.n_cars
        self.Ts = run.controller.Ts
        if plants is not None and len(plants) != n:
            raise ValueError(f"plants: expected {n}, got {len(plants)}")
        disturbance = None if sc.disturbance is None or sc.disturbance.calm else \
            sc.disturbance.on_road(self.road)
        self.plants = list(plants) if plants is not None else \
            [_plant(run, i, disturbance) for i in range(n)]
        gap = pl.start_gap if pl is not None else 0.0
        fr = self._frame = self.ref.frame(np.array([sc.s_start + (n - 1 - i) * gap
                                                    for i in range(n)]))
        for i in range(n):
            xy0 = fr.xy[i] + sc.offset_m * fr.normal[i]
            self.plants[i].reset([xy0[0], xy0[1], fr.heading[i], sc.speed.v0, 0.0, 0.0])
        self.vehicles = [vehicle_of(run, i) for i in range(n)]
        self.radars = [None if pl is None or self.graph.predecessor(i) is None else
                       Radar(pl.radar, seed=np.random.SeedSequence([sc.seed, i, 77]),
                             ego_length_m=self.vehicles[i].length_m) for i in range(n)]
        self.sensors = [None if sc.sensing is None else
                        Sensors(sc.sensing, np.random.SeedSequence([sc.seed, i, 11]))
                        for i in range(n)]
        self.steps = int(round(sc.duration_s / self.Ts))
        # one (steps, series) table per car, column-major: each series a contiguous column
        # (the dict's views), a step one row written at once (_log_row)
        self._tables = [np.full((self.steps, len(SERIES)), np.nan, order="F") for _ in range(n)]
        self.logs = [dict(zip(SERIES, tb.T)) for tb in self._tables]
        self.hlogs: list[dict] = [{} for _ in range(n)] if horizon_logs else []
        self.lane_change_s: float | None = None
        self.done = 0
        self._states: list | None = None
        self._last: list[StepRecord | None] = [None] * n

    def states(self) -> list:
        """The true states of the plants now."""
        return [p.state for p in self.plants]

    def start_s(self, i: int) -> float:
        """Car ``i``'s progress at the start [m] (the leader's virtual point starts there)."""
        return float(self._frame.s[i])

    def lane_change(self, k: int):
        """The new common reference if the lane change starts at step ``k``, else None."""
        sc, t = self.run.scenario, k * self.Ts
        lc = sc.lane_change
        if lc is None or self.lane_change_s is not None or t + 1e-9 < lc.t_s:
            return None
        self.lane_change_s = float(self.logs[0]["s"][k - 1] if k else self._frame.s[0]) \
            + lc.lead_m
        self.ref = lane_change_reference(self.run, self.road, self.lane_change_s)
        return self.ref

    def observe(self, k: int):
        """Step ``k``'s true states, each follower's radar return on the true scene (the
        world's knowledge, not the car's) and each car's sensor reading (None: ideal)."""
        t = k * self.Ts
        states = self._states = self.states()
        returns = radar_returns(self.radars, states, self.vehicles)
        meas = [None if sn is None else sn.measure(t, states[i])
                for i, sn in enumerate(self.sensors)]
        return states, returns, meas

    def advance(self, k: int, records: list) -> bool:
        """Every plant from t_k to t_{k+1} under its car's command, and the log rows of
        step ``k``. A car without a record (None: it missed its deadline) holds its last
        command; its row repeats its last record's fields on its true state. Returns
        whether the leader reached the end of the lane."""
        t, states = k * self.Ts, self._states
        for i in range(self.n):
            rec = records[i] if records[i] is not None else self.held(i, k)
            self._last[i] = rec
            self.plants[i].step(rec.command, self.Ts)
            _log_row(self._tables[i], k, t, states[i], rec, self.ref)
            if self.hlogs and rec.lane_margin is not None:
                for key, val in (("t", t), ("lane_margin_m", rec.lane_margin),
                                 ("gap_margin_m", rec.gap_margin)):
                    self.hlogs[i].setdefault(key, []).append(val)
        self.done = k + 1
        lead = records[0] if records[0] is not None else self._last[0]
        return lead.s0 >= self.ref.length - self.run.scenario.s_end_margin

    def held(self, i: int, k: int, *, brake: bool = False) -> StepRecord:
        """Car ``i``'s record at step ``k`` (after :meth:`observe`) when it gave none: its
        last command held or, with ``brake``, stepped toward the controller's braking
        fallback (``controller.brake_D`` at the rate limit ``D_rate_max``, δ held), on
        its true state's projection."""
        rec = self._held(i, k, self._states[i])
        if brake:
            D = max(self.run.controller.brake_D,
                    float(rec.command[0]) - self.vehicles[i].D_rate_max * self.Ts)
            delta = float(rec.command[1])
            rec = rec._replace(command=np.array([D, delta]), u=np.array([D, delta, 0.0]))
        return rec

    def _held(self, i: int, k: int, x) -> StepRecord:
        prev = self._last[i]
        guess = float(self.logs[i]["s"][k - 1]) if k else self.start_s(i)
        s, e_c, e_l = self.ref.project_point(float(x[0]), float(x[1]), guess)
        if prev is None:
            return StepRecord(np.zeros(2), np.zeros(3), s, e_c, e_l, math.nan, math.nan,
                              0.0, 0, 0, 0.0, 0.0, math.nan, math.nan, 0, 0, math.nan, 0.0,
                              dict.fromkeys(TIMING_KEYS, 0.0), broadcast=False)
        return prev._replace(s0=s, e_c=e_c, e_l=e_l, est_ms=0.0, x_hat=None,
                             timings=dict.fromkeys(TIMING_KEYS, 0.0), lane_margin=None,
                             gap_margin=None, broadcast=False)

    def result(self, cars, counters, transitions, stats, wall, cpu, stopped) -> SimResult:
        """The run so far as a :class:`SimResult` (the steps done)."""
        m = self.done
        logs = [{key: val[:m] for key, val in lg.items()} for lg in self.logs]
        hlogs = [{key: np.array(val) for key, val in h.items()} for h in self.hlogs]
        return SimResult(logs=logs, counters=counters, cars=cars, reference=self.ref,
                         wall_s=wall, cpu_s=cpu, lane_change_s=self.lane_change_s,
                         interrupted=stopped, horizon_logs=hlogs, transitions=transitions,
                         channel_stats=stats)


def lane_change_reference(run: RunConfig, road, s_start: float):
    """The upper layer's lane-change path starting at progress ``s_start`` [m]."""
    sc = run.scenario
    lc = sc.lane_change
    return road.lane_change_reference(sc.lane, lc.lane_to, s_start, lc.length_m)


def radar_returns(radars, states, vehicles) -> list:
    """Each follower's radar on the true scene (``vehicles``: each car's body;
    :func:`~platoonmpc.estimation.radar.scene_returns`)."""
    return scene_returns(radars, states, [(v.length_m, v.width_m) for v in vehicles])


def positions(channel, t: float, states, cars=None) -> None:
    """Tell a distance-aware channel where the cars are (their antennas, at the CoG);
    ``cars``: the ids of ``states`` (default 0 … n−1)."""
    if hasattr(channel, "set_positions"):
        ids = range(len(states)) if cars is None else cars
        channel.set_positions(t, {i: (float(st[0]), float(st[1])) for i, st in zip(ids, states)})


def _log_row(table: np.ndarray, k: int, t: float, x, rec: StepRecord, reference) -> None:
    """Row ``k`` (the columns of :data:`SERIES`, in that order) of a car's log table, from the *true*
    state: with an estimator the controller's own progress and errors are those of its
    estimate, so they are projected anew."""
    s_true, e_c, e_l, est = rec.s0, rec.e_c, rec.e_l, (0.0, 0.0, 0.0)
    if rec.x_hat is not None:
        s_true, e_c, e_l = reference.project_point(float(x[0]), float(x[1]), rec.s0)
        d = rec.x_hat - np.asarray(x, float)
        est = (math.hypot(d[0], d[1]), math.remainder(d[2], 2 * math.pi), d[3])
    tm = rec.timings
    row = (t, x[0], x[1], x[2], x[3], x[4], x[5], rec.u[0], rec.u[1], rec.u[2], s_true,
           e_c, e_l, rec.s_ref, rec.v_ref, rec.slack_max, rec.qp_status, rec.fallback,
           tm["qp_iter"], tm["qp_ms"], tm["qp_solver_ms"], tm["build_ms"], tm["step_ms"],
           tm["gp_ms"], rec.tight_lane_max_m, rec.tight_gap_max_m, rec.front_s,
           rec.front_sigma, rec.heard, rec.regime, rec.gap, est[0], est[1], est[2],
           rec.est_ms)
    put = _ROW[0] if _ROW else _row_writer()
    if put is None or not put(table, k, row):
        table[k] = row


_ROW_SOURCE = r"""
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

/* put(table, k, row): row k of a float64 table (any strides) from a tuple of as many
   Python floats or ints (float subclasses such as NumPy's float64 included); False,
   nothing written, for anything else (the caller's NumPy assignment then decides) */
static PyObject *put(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    if (n != 3) {
        PyErr_SetString(PyExc_TypeError, "put takes 3 arguments");
        return NULL;
    }
    Py_ssize_t k = PyLong_AsSsize_t(a[1]);
    if (k == -1 && PyErr_Occurred()) { PyErr_Clear(); Py_RETURN_FALSE; }
    PyObject *row = a[2];
    if (!PyTuple_CheckExact(row)) Py_RETURN_FALSE;
    Py_buffer b;
    if (PyObject_GetBuffer(a[0], &b, PyBUF_STRIDES | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyErr_Clear();
        Py_RETURN_FALSE;
    }
    Py_ssize_t m = PyTuple_GET_SIZE(row);
    int ok = b.ndim == 2 && b.itemsize == 8 && strcmp(b.format, "d") == 0 && k >= 0
             && k < b.shape[0] && b.shape[1] == m && m <= 256;
    double v[256];
    for (Py_ssize_t j = 0; ok && j < m; ++j) {
        PyObject *o = PyTuple_GET_ITEM(row, j);
        if (PyFloat_Check(o)) v[j] = PyFloat_AS_DOUBLE(o);
        else if (PyLong_Check(o)) {
            v[j] = PyLong_AsDouble(o);
            if (v[j] == -1.0 && PyErr_Occurred()) { PyErr_Clear(); ok = 0; }
        } else ok = 0;
    }
    if (ok) {
        char *base = (char *)b.buf + k * b.strides[0];
        for (Py_ssize_t j = 0; j < m; ++j) *(double *)(base + j * b.strides[1]) = v[j];
    }
    PyBuffer_Release(&b);
    if (ok) Py_RETURN_TRUE;
    Py_RETURN_FALSE;
}

static PyMethodDef methods[] = {
    {"put", (PyCFunction)(void (*)(void))put, METH_FASTCALL, NULL},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "pmpc_log_row", NULL, -1, methods};

PyMODINIT_FUNC PyInit_pmpc_log_row(void) { return PyModule_Create(&module); }
"""
_ROW: list = []  # [put or None] once tried


def _row_writer():
    """``put(table, k, row)`` of a small extension module: the log row written from its
    tuple of Python numbers without NumPy's sequence conversion (measured on recorded
    rows: :func:`_log_row` 3.8 → 2.7 µs; the same doubles: a float as it is, an int
    rounded as ``float()`` does), or None without a compiler or Python's headers."""
    if not _ROW:
        mod = compiled_extension("pmpc_log_row", _ROW_SOURCE)
        _ROW.append(None if mod is None else mod.put)
    return _ROW[0]

