"""The car as an agent: its measurement, radar and inbox in; a command and a broadcast out.

A :class:`Car` owns its controller (:class:`~platoonmpc.mpc.controller.MpccController`),
what it has heard from the others, its predecessor filter, its link monitor and its
supervisor; for the leader, the exogenous speed profile. It never reads another car's
objects: everything it knows of its neighbours arrived as bytes (Section II-A) or through
its own radar. One step:

1. decode the inbox (malformed bytes are counted and dropped: a broken or hostile message
   never crashes a car) and check each new message's plausibility (physics, the sender's
   own history; :mod:`platoonmpc.comm.plausibility`);
2. advance the predecessor Kalman filter with this step's radar return
   (:mod:`platoonmpc.estimation.predecessor`, the paper's "simple velocity model");
3. reconstruct the neighbours' progress over the horizon on the common reference
   (:mod:`.neighbour`); a predecessor message that contradicts the radar track is
   rejected; an accepted one corrects the filter (auxiliary, as in the paper);
4. grade the links and let the supervisor choose the regime
   (:mod:`platoonmpc.supervisor`); move the gap reference toward its policy;
5. the progress reference (the leader's virtual point previewed over the horizon,
   :meth:`~platoonmpc.sim.scenario.SpeedProfile.preview`; a follower's eq. (2) or its
   regime's, closing or opening a gap without V2V at a bounded speed relative to its
   target and not closing on a braking predecessor, :mod:`.guidance`) and the
   rear-end row's front-car data (III-B.3);
6. one controller step; broadcast the plan's position means and covariances and the regime.

The same object runs in the in-process simulator (:mod:`platoonmpc.sim.simulator`), in a
campaign worker and as its own process on a network. The cars of one process share the
per-message work they would repeat on the same broadcast (decoding, physics check,
reconstruction; :mod:`.shared`): a memo, so each car still computes what it would alone.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..comm.message import (MessageError, Regime, V2VMessage, all_finite,
                            zero_covariances)
from ..comm.plausibility import PlausibilityChecker, PlausibilityConfig
from ..estimation.predecessor import (PredecessorConfig, PredecessorEstimator, path_speed,
                                      v2v_measurement)
from ..estimation.radar import RadarConfig
from ..mpc.horizon import Context, StepResult, run_phases
from ..supervisor.links import LinkMonitor
from ..supervisor.regime import GapReference, Supervisor, SupervisorConfig
from ..vehicle.params import VehicleParams
from .graph import NeighbourWeights
from .guidance import follower_reference, formation_offset, front_bound, shaped_reference
from .neighbour import NeighbourPrediction
from .shared import SHARED

__all__ = ["Car", "CarStep", "Spoof"]

TRACK_MAX_AGE_S = 0.5  # outside ACC, a radar track coasting longer than this is not used


@dataclass(frozen=True)
class Spoof:
    """A faulty or hostile sender: from ``t_s`` [s] on, the car broadcasts its plan
    shifted ``ahead_m`` [m] along its heading (for the plausibility scenarios)."""

    t_s: float
    ahead_m: float


class _Prepared(NamedTuple):
    """What :meth:`Car.prepare` hands to :meth:`Car.act`."""

    t: float
    x: np.ndarray
    est_ms: float
    ctx: Context
    v_ref: float
    gap: float
    regime: Regime
    heard: int


@dataclass
class CarStep:
    """What one car step produced.

    Attributes
    ----------
    command : ndarray (2,)
        ``[D, δ]`` for the plant.
    message : bytes or None
        The broadcast (:class:`~platoonmpc.comm.message.V2VMessage` bytes); None when
        the plan is not finite (nothing is sent).
    result : StepResult
        The controller's step.
    s_ref, v_ref : float
        Progress reference [m] and its speed [m/s] at node 0.
    front_s, front_sigma : float
        Predecessor progress [m] and σ_s [m] at node 0 used by the rear-end row (NaN: none).
    neighbours_heard : int
        Neighbours of eq. (2) with a prediction this step.
    regime : Regime
        The car's regime this step.
    gap : float
        Its gap reference [m] (NaN for the leader).
    x_hat : ndarray (6,) or None
        The state estimate the controller used (None with ideal sensing).
    est_ms : float
        Wall time of the state estimator's step [ms] (0 with ideal sensing).
    """

    command: np.ndarray
    message: bytes | None
    result: StepResult
    s_ref: float
    v_ref: float
    front_s: float
    front_sigma: float
    neighbours_heard: int
    regime: Regime = Regime.OPERATIONAL
    gap: float = math.nan
    x_hat: np.ndarray | None = None
    est_ms: float = 0.0


class Car:
    """One car of the platoon (an agent; Sections II-A, III, IV).

    Parameters
    ----------
    car_id : int
        Index in the platoon, 0 = leader (front).
    params : VehicleParams
        This car's nominal parameters (also its broadcast body size).
    controller : RecedingHorizonController
        This car's own controller (configured with its T_s and N_p).
    reference : Centerline
        The common reference path (every car's, II-A).
    weights : ndarray (n,)
        Row i of the graph's weights n_ij (eq. 2); zero for the leader.
    predecessor : int or None
        The car ahead (rear-end constraint, radar target), None for the leader.
    d0 : float
        Spacing offset d0 of eq. (2) [m].
    profile : SpeedProfile or None
        The leader's exogenous speed profile; None for a follower.
    tail_speed_std_mps : float
        Speed std [m/s] by which a received plan's extension past its horizon grows σ_s.
    supervisor, plausibility, predecessor_filter, radar : configs
        Of the regime supervisor, the V2V checks, the predecessor Kalman filter and the
        radar whose noise the filter assumes.
    spoof : Spoof or None
        Make this car a faulty sender.
    estimator : StateEstimator or None
        The car's own state estimator (:mod:`platoonmpc.estimation.state`); None: ideal
        sensing, the car is handed its true state.
    """

    def __init__(self, car_id: int, params: VehicleParams, controller, reference, *,
                 weights: np.ndarray, predecessor: int | None, d0: float, profile=None,
                 tail_speed_std_mps: float = 0.5,
                 supervisor: SupervisorConfig = SupervisorConfig(),
                 plausibility: PlausibilityConfig = PlausibilityConfig(),
                 predecessor_filter: PredecessorConfig = PredecessorConfig(),
                 radar: RadarConfig = RadarConfig(), spoof: Spoof | None = None,
                 estimator=None):
        self.id, self.params, self.controller = int(car_id), params, controller
        self.reference = reference
        self.weights = np.asarray(weights, float)
        self.listens = tuple(int(j) for j in np.flatnonzero(self.weights > 0))
        self._eq2 = NeighbourWeights(self.id, self.weights)  # eq. (2)'s weights, kept
        self.predecessor = predecessor
        self.d0, self.profile = float(d0), profile
        self.tail_std = float(tail_speed_std_mps)
        self.spoof = spoof
        cfg = controller.cfg
        self.Ts, self.N, self.beta = cfg.Ts, cfg.N, cfg.limits.beta
        self._horizon = np.arange(self.N + 1) * self.Ts
        self._zero_cov = zero_covariances(self.N + 1)  # the broadcast's without the GP
        self._needed = set(self.listens) | ({predecessor} if predecessor is not None else set())
        self._only_listens = self._needed == set(self.listens)  # heard: eq. (2)'s senders only
        self._latest: dict[int, V2VMessage] = {}
        self._pred: dict[int, tuple[float, NeighbourPrediction]] = {}
        self._seq = 0
        self.s_pt = self.v_pt = 0.0  # the leader's virtual point
        self._stopped_at = None        # when it came to rest at the profile's stop [s]
        self.messages_received = self.messages_rejected = self.broadcasts_skipped = 0
        self._offset = self._speed = 0.0  # broadcast: formation offset [m], own speed [m/s]
        self.checker = PlausibilityChecker(plausibility)
        self._close_rate = supervisor.close_rate_mps
        self._open_rate = supervisor.open_rate_mps
        self.links = LinkMonitor(sorted(self._needed), self.Ts, window_s=supervisor.window_s,
                                 fair_missed=supervisor.fair_missed,
                                 poor_missed=supervisor.poor_missed,
                                 fair_ratio=supervisor.fair_ratio,
                                 poor_ratio=supervisor.poor_ratio)
        self.supervisor = Supervisor(self.id, supervisor, self.listens, predecessor)
        self.gap_ref = GapReference(supervisor, self.d0, self.Ts)
        self.kf = None if predecessor is None else PredecessorEstimator(
            predecessor_filter, radar, ego_length_m=params.length_m)
        self.estimator = estimator  # None: the car is handed its true state (ideal sensing)
        self._estimated = None      # (x̂, its wall time [ms]) of this step's estimate()
        self._u_applied = None

    @property
    def regime(self) -> Regime:
        return self.supervisor.regime

    # ------------------------------------------------------------------ lifecycle
    def start(self, t: float, state6, s0: float | None = None) -> bytes:
        """Start the car at its measured state at time ``t`` [s]; its first broadcast.

        ``s0`` [m] starts the leader's virtual point (default: the car's projection).
        The first message is the constant-speed plan of one period earlier (sent at
        ``t − T_s``, to be sent then: a formed platoon has exchanged plans before its first
        control step); the controller starts its own plan at its first step, as a fresh
        one does.
        """
        x = np.asarray(state6, float)
        if self.estimator is not None:  # a car knows where it starts, to its prior
            self.estimator.reset(x, t0=t)
        s_car = float(self.reference.project(x[None, :2]).s[0])
        self._s_own = s_car
        v = max(x[3], 0.0)
        self._speed = min(v, 150.0)
        xy = self.reference.frame(s_car + v * (self._horizon - self.Ts)).xy
        if self.profile is not None:
            self.s_pt = s_car if s0 is None else float(s0)
            self.v_pt = float(self.profile.v0)
        return self._message(t - self.Ts, xy, self._zero_cov, np.full(self.N + 1, x[2]))

    def set_reference(self, reference) -> None:
        """The upper layer replaces the common reference (lane change, IV-A.2)."""
        self.reference = reference
        self._pred.clear()  # progress guesses belong to the old path

    # ------------------------------------------------------------------ one step
    def step(self, t: float, state6, inbox, radar=None, measurement=None) -> CarStep:
        """One control step at time ``t`` [s] from the inbox (bytes), this step's radar
        return (``RadarReturn`` or None) and either the car's state (ideal sensing:
        ``state6``) or, with an estimator, its sensors' ``measurement``, from which the
        estimator's x̂ is what the car knows of itself.

        The same as :meth:`estimate`, :meth:`prepare` and :meth:`act` in turn; a world
        stepping many cars in one process may run each phase for all of them before the
        next (the cars do not interact within a step), which keeps each phase's code and
        data warm in the caches.
        """
        self.estimate(measurement)
        return self.act(self.prepare(t, state6, inbox, radar))

    def estimate(self, measurement=None) -> None:
        """Phase 1 of :meth:`step`: the state estimator's step on this step's reading
        (nothing with ideal sensing)."""
        if self.estimator is not None:
            t0 = time.perf_counter()
            x = self.estimator.step(self._u_applied, measurement)
            self._estimated = (x, 1e3 * (time.perf_counter() - t0))

    def prepare(self, t: float, state6, inbox, radar=None) -> "_Prepared":
        """Phase 2 of :meth:`step` (after :meth:`estimate`): the inbox, the radar, the
        neighbours, the regime and the controller's context; for :meth:`act`."""
        if self.estimator is not None:
            x, est_ms = self._estimated
            self._estimated = None
        else:
            x, est_ms = np.asarray(state6, float), 0.0
        fresh = self._read(inbox)
        s_own, v_own = self._own(x)
        self._speed = min(max(v_own, -20.0), 150.0)
        if self.kf is not None:
            self.kf.step(t, s_own, v_own, radar)
        track_fresh = self.kf is not None and self.kf.initialised and \
            self.kf.track_age_s <= TRACK_MAX_AGE_S
        heard = self._reconstruct(t, fresh, track_fresh)
        self.links.update(t, {j: m.t_send for j, m in fresh.items()})
        regime = self.supervisor.step(t, self.links)
        gap = math.nan
        front = (None, None)
        if self.profile is not None:
            s_ref, _ = self.profile.preview(self.s_pt, self.v_pt, self.Ts, self.N, t,
                                            self._stopped_at)
            v_ref = self.v_pt
        else:
            track = self._track(regime, track_fresh)
            seen = heard.get(self.predecessor)
            seen = track[0][0] if seen is None and track is not None else \
                (None if seen is None else seen.s[0])
            gap = self.gap_ref.advance(regime, v_own,
                                       measured=None if seen is None else seen - s_own)
            s_ref = follower_reference(self.id, regime, self._eq2, self.listens, heard,
                                       self.predecessor, gap, self.d0, track)  # g at every node
            if s_ref is None:  # nothing known ahead: hold the own speed
                s_ref = s_own + max(v_own, 0.0) * self._horizon
            else:
                braking = track is not None and self.kf.braking  # no closing on a brake
                s_ref = shaped_reference(s_ref, s_own, regime, self.Ts,
                                         self._close_rate, self._open_rate, hold=braking)
            v_ref = float((s_ref[1] - s_ref[0]) / self.Ts)
            front = front_bound(regime, heard.get(self.predecessor), track, self.beta)
            self._offset = formation_offset(heard, self.predecessor, gap, self.d0)
        ctx = Context(reference=self.reference, s_ref=s_ref, front_s=front[0],
                      front_sigma=front[1],
                      state_cov=None if self.estimator is None else self.estimator.P_hat)
        return _Prepared(t, x, est_ms, ctx, v_ref, gap, regime,
                         len(heard) if self._only_listens else
                         sum(j in heard for j in self.listens))

    def act(self, prep: "_Prepared") -> CarStep:
        """Phase 3 of :meth:`step`: the controller's step on :meth:`prepare`'s context and
        the broadcast of its plan."""
        return run_phases(self.act_phases(prep))

    def act_phases(self, prep: "_Prepared"):
        """:meth:`act` as a generator over the controller's phases
        (:meth:`~platoonmpc.mpc.horizon.RecedingHorizonController.step_phases`; one phase
        for a controller without them), returning the :class:`CarStep`: a world runs the
        phases of several cars in turn with :func:`~platoonmpc.mpc.horizon.run_lockstep`."""
        t, x, ctx, front_s, front_sigma = prep.t, prep.x, prep.ctx, prep.ctx.front_s, \
            prep.ctx.front_sigma
        phases = getattr(self.controller, "step_phases", None)
        res = (yield from phases(x, t, ctx)) if phases is not None else \
            self.controller.step(x, t, ctx)
        self._s_own = res.s0
        self._u_applied = res.command
        cov = res.cov_pred[:, :2, :2] if res.cov_pred is not None else self._zero_cov
        msg = None
        if all_finite(res.x_pred[:, :3]) and (cov is self._zero_cov or all_finite(cov)):
            msg = self._message(t, res.x_pred[:, :2], cov, res.x_pred[:, 2])
        else:  # a plan that is no plan is not broadcast: the neighbours' copy ages instead
            self.broadcasts_skipped += 1
        out = CarStep(command=res.command, message=msg, result=res,
                      s_ref=float(ctx.s_ref[0]), v_ref=prep.v_ref,
                      front_s=math.nan if front_s is None else float(front_s[0]),
                      front_sigma=math.nan if front_sigma is None else float(front_sigma[0]),
                      neighbours_heard=prep.heard, regime=prep.regime, gap=prep.gap,
                      x_hat=x if self.estimator is not None else None, est_ms=prep.est_ms)
        if self.profile is not None:  # the virtual point moves on (after its use, as before)
            self.s_pt, self.v_pt, self._stopped_at = self.profile.advance(
                self.s_pt, self.v_pt, self.Ts, t, self._stopped_at)
        return out

    # ------------------------------------------------------------------ internals
    def _message(self, t: float, xy: np.ndarray, cov: np.ndarray, psi: np.ndarray) -> bytes:
        if self.spoof is not None and t + 1e-9 >= self.spoof.t_s:
            xy = xy + self.spoof.ahead_m * np.column_stack([np.cos(psi), np.sin(psi)])
        wire = V2VMessage.encode(self.id, self._seq, float(t), self.Ts, self.params.length_m,
                                 self.params.width_m, self.regime, xy, cov,
                                 self._offset, self._speed)
        self._seq += 1
        return wire

    def _read(self, inbox) -> dict[int, V2VMessage]:
        """Decode and check the inbox: the newest plausible new message per needed sender."""
        fresh: dict[int, V2VMessage] = {}
        for payload in inbox:
            self.messages_received += 1
            try:
                msg = SHARED.decode(payload)
            except MessageError:
                self.messages_rejected += 1
                continue
            j = msg.sender
            newest = fresh.get(j) or self._latest.get(j)
            if j not in self._needed or (newest is not None and msg.seq <= newest.seq):
                continue  # not a neighbour, or a duplicate or late (reordered) message
            why = SHARED.check(self.checker, msg)
            if why is not None:
                self.checker.reject(why)
                self.messages_rejected += 1
                continue
            fresh[j] = msg
        return fresh

    def _own(self, x: np.ndarray) -> tuple[float, float]:
        """The car's own progress [m] and path speed [m/s] on the reference.

        The speed leaves out the 1/(1 − κ e_c) factor of the Frenet kinematics: |κ e_c| is
        below 1e-3 in a lane (0.2 m off a 350 m radius), and a one-point curvature costs
        as much as the projection.
        """
        guess = float(self.controller.xbar[0, 6]) if self.controller.xbar is not None \
            else self._s_own
        s, e_c, _, heading = self.reference.project_point_heading(float(x[0]), float(x[1]),
                                                                  guess)
        return s, path_speed(x, heading, 0.0, e_c)

    def _reconstruct(self, t: float, fresh: dict, track_fresh: bool
                     ) -> dict[int, NeighbourPrediction]:
        """Neighbours' predictions re-aligned to ``t``; the predecessor's fresh message is
        checked against the radar track (``track_fresh``: it has a recent return), and
        corrects the filter when it passes."""
        out = {}
        for j in self._needed:
            msg = fresh.get(j)
            if msg is not None:
                kept = self._pred.get(j)  # the last accepted plan's, if this one fails
                p = self._prediction(t, j, msg)
                why = None
                if track_fresh and j == self.predecessor:
                    s_t, sig_t = self.kf.predict_now()
                    why = self.checker.check_radar(float(p.s[0]), float(p.sigma_s[0]),
                                                   s_t, sig_t)
                if why is None:
                    self.checker.remember(msg)
                    self._latest[j] = msg  # (and _prediction has kept p as _pred[j])
                    out[j] = p
                    if j == self.predecessor:
                        if msg.length_m != self.kf.predecessor_length_m:
                            self.kf.set_predecessor_length(msg.length_m)
                        self.kf.correct_v2v(*v2v_measurement(p, self.Ts, self.tail_std))
                    continue
                self.checker.reject(why)
                self.messages_rejected += 1
                del fresh[j]  # treated as lost: nothing of its plan is used, not even now
                if kept is None:
                    del self._pred[j]
                else:
                    self._pred[j] = kept
            old = self._latest.get(j)
            if old is not None:
                out[j] = self._pred[j][1] if self._pred[j][0] == t else self._prediction(t, j, old)
        return out

    def _prediction(self, t: float, j: int, msg: V2VMessage) -> NeighbourPrediction:
        if j in self._pred:  # warm: the previous reconstruction at the message's node times
            t_prev, prev = self._pred[j]
            p = SHARED.reconstruct_after(msg, self.reference, t, self.Ts, self.N + 1, t_prev,
                                         prev, self.tail_std)
        else:
            p = SHARED.reconstruct(msg, self.reference, t, self.Ts, self.N + 1, None,
                                   self.tail_std)
        self._pred[j] = (t, p)
        return p

    def _track(self, regime: Regime, fresh: bool):
        """The radar track's prediction over the horizon, when it may be used (``fresh``:
        a return within ``TRACK_MAX_AGE_S``; in ACC an older track still is)."""
        if self.kf is None or not self.kf.initialised:
            return None
        if regime != Regime.ACC and not fresh:
            return None
        return self.kf.predict_horizon(self.N + 1, self.Ts)
