"""A forward ACC radar: range and range rate to the car ahead in the ego's path.

The paper's ACC fallback (Section IV-B, the GDU *unsafe* regime) reconstructs the
predecessor from "radar-like measurements". :class:`Radar` produces them from the true
scene, which only the world owns (PLATOON-DESIGN.md): the world passes the true 6-states
``[X, Y, φ, v_x, v_y, ω]`` of the ego and of every other car, and the car receives a
:class:`RadarReturn` or ``None``. The radar never sees V2V.

Geometry (all in the sensor frame: origin at the ego's front-bumper centre, ``x`` along
the ego heading φ, ``y`` to the left):

* **Field of view.** A far cone ``|azimuth| ≤ fov_half_angle_deg`` up to ``range_max_m``
  and, as two-beam ACC radars have (a narrow long-range scan and a wide short-range scan
  for cut-ins and close following, e.g. Continental ARS 30x/40x, Bosch MRR), a near cone
  ``|azimuth| ≤ near_fov_half_angle_deg`` up to ``near_range_m`` (``0`` disables it). A
  car is seen when part of its body rectangle lies inside one of the two sectors.
* **Range.** The distance from the sensor to the nearest point of the target's body that
  lies inside the field of view (the nearest point of body ∩ cone, computed exactly: the
  body's nearest point if it is inside the cone, otherwise the nearest entry of a cone
  edge into the body, since the minimum of a convex distance over a convex set lies on the
  active constraint). A car straight ahead at CoG distance ``d`` gives
  ``d − (L_ego + L_target)/2``.
* **Range rate.** The inertial velocity of that body point of the target (its CoG
  velocity plus ``ω × r``) minus that of the sensor point of the ego, projected on the
  line of sight; positive when the range opens. By the envelope theorem it is the time
  derivative of the range (away from corners where the nearest point jumps).
* **Target selection** (what an ACC radar reports as "the car ahead in the same lane"):
  the nearest visible car whose body overlaps the *in-path corridor*, a band of half-width
  ``path_half_width_m`` around the ego's predicted course, the circle through the sensor
  tangent to the heading with curvature ``ω / max(v_x, course_min_speed_mps)`` (the usual
  yaw-rate course prediction). Only the selected car is reported, so a closer car in the
  path hides a farther one; cars outside the corridor do not occlude (their line of sight
  to an in-path car is to the side).

Noise: Gaussian on range, range rate and azimuth (``sigma_*``), constant biases, and a
missed detection with probability ``dropout_prob``; drawn from a seeded generator, the
same number of draws at every call whatever the scene, so a run is reproducible and the
noise of step k does not depend on what was in view before.

One call costs a few microseconds per car in the scene (pure float arithmetic: for the
handful of cars of a platoon it is faster than NumPy's per-call overhead). The world
measures every car's radar on the same scene with :func:`scene_returns`: with a C
compiler all the true returns in one call of a native kernel (:mod:`._native`, the same
operations and numbers as :meth:`Radar.true_return`, which stays the reference), else
from :data:`SCENE_ARRAY_MIN_CARS` cars on with the cars around each sensor found by array
operations over all pairs, so that a long platoon's cost per car does not grow with the
cars within a radar's reach (the same returns, draw for draw).
"""

from __future__ import annotations

import math
from typing import Annotated, NamedTuple, Sequence

import numpy as np
from pydantic import Field, ValidationInfo, field_validator
from pydantic_core import PydanticCustomError

from ..config import Frozen
from ..vehicle.params import VehicleParams
from . import _native

Pose = Sequence[float]
"""A true planar 6-state ``[X, Y, φ, v_x, v_y, ω]`` [m, m, rad, m/s, m/s, rad/s] (body-frame
velocities, as the plant's state)."""

NonNeg = Annotated[float, Field(ge=0.0)]

_DEFAULT_LENGTH_M = VehicleParams.model_fields["length_m"].default  # the paper car
_NOISE_BLOCK = 256  # calls per block of pre-drawn noise (amortises the generator's call)


def _norm(a: float, b: float) -> float:
    """``sqrt(a² + b²)``, the radar's distances (correctly rounded operations, so the
    native kernel of :mod:`._native` gives the same bits; the squares cannot overflow
    for distances in metres, and their relative error is a few 1e-16)."""
    return math.sqrt(a * a + b * b)


class RadarConfig(Frozen):
    """Forward radar of one car (paper Section IV-B: the ACC regime's onboard sensing).

    Build it with :func:`platoonmpc.config.build` to get a
    :class:`~platoonmpc.errors.ConfigError` naming the field (e.g.
    ``RadarConfig.range_max_m: Input should be greater than 0 (got -1)``).
    """

    range_max_m: float = Field(150.0, gt=0, le=1000, description="far-cone range limit [m]")
    fov_half_angle_deg: float = Field(
        9.0, gt=0, lt=90, description="far-cone half-angle of the azimuth field of view [deg]")
    near_range_m: float = Field(
        30.0, ge=0, le=1000, description="near-cone range limit [m], ≤ range_max_m; 0: none")
    near_fov_half_angle_deg: float = Field(
        45.0, gt=0, lt=90, description="near-cone half-angle [deg], ≥ fov_half_angle_deg")
    path_half_width_m: float = Field(
        1.5, gt=0, le=100, description="half-width of the in-path corridor around the "
        "predicted course [m]; the default (ego half-width 0.9 m + 0.6 m) rejects a car "
        "centred in a 3.5 m neighbouring lane (3.5 − 0.9 > 1.5)")
    course_min_speed_mps: float = Field(
        2.0, gt=0, le=100, description="speed floor of the course curvature ω / v_x [m/s]")
    sigma_range_m: NonNeg = Field(0.1, le=100, description="range noise σ_r [m]")
    sigma_range_rate_mps: NonNeg = Field(0.1, le=100, description="range-rate noise σ_ṙ [m/s]")
    sigma_azimuth_deg: NonNeg = Field(0.1, le=10, description="azimuth noise σ [deg]")
    range_bias_m: float = Field(0.0, ge=-10, le=10, description="constant range bias [m]")
    range_rate_bias_mps: float = Field(
        0.0, ge=-10, le=10, description="constant range-rate bias [m/s]")
    dropout_prob: float = Field(
        0.0, ge=0, le=1, description="probability that a car in view is not reported [-]")

    @field_validator("near_range_m")
    @classmethod
    def _near_inside_far(cls, value: float, info: ValidationInfo) -> float:
        far = info.data.get("range_max_m")
        if far is not None and value > far:
            raise PydanticCustomError(
                "radar_near", f"must not exceed range_max_m ({far} m): the near cone is "
                              "the short-range scan")
        return value

    @field_validator("near_fov_half_angle_deg")
    @classmethod
    def _near_wider(cls, value: float, info: ValidationInfo) -> float:
        far = info.data.get("fov_half_angle_deg")
        if far is not None and value < far:
            raise PydanticCustomError(
                "radar_near", f"must be ≥ fov_half_angle_deg ({far} deg): the near cone "
                              "is the wide one")
        return value


class Target(NamedTuple):
    """Another car of the true scene: its 6-state and body rectangle (CoG at the centre,
    as :func:`platoonmpc.sim.metrics.body_corners`)."""

    state: Pose
    length_m: float
    width_m: float


class RadarReturn(NamedTuple):
    """One radar detection (noisy).

    Attributes
    ----------
    range_m : float
        Distance [m] from the sensor to the nearest visible point of the target's body,
        ≥ 0.
    range_rate_mps : float
        Its rate of change [m/s], positive when opening (a closing car is negative).
    azimuth_rad : float
        Bearing of that point from the boresight [rad], left positive.
    """

    range_m: float
    range_rate_mps: float
    azimuth_rad: float


class Radar:
    """A seeded forward radar (see the module docstring for the geometry).

    Parameters
    ----------
    cfg : RadarConfig
        Sensor configuration.
    seed : int
        Seed of its noise generator (one generator per radar: two cars never share one).
    ego_length_m : float
        Length [m] of the car carrying it: the sensor sits ``ego_length_m / 2`` ahead of
        the CoG (the front-bumper centre). Default the paper car's 4.75 m.
    """

    def __init__(self, cfg: RadarConfig, seed: int = 0, *,
                 ego_length_m: float = _DEFAULT_LENGTH_M) -> None:
        if not 0 < ego_length_m <= 30:
            raise ValueError(f"ego_length_m must be in (0, 30] m, got {ego_length_m!r}")
        self.cfg = cfg
        self.mount_x_m = 0.5 * float(ego_length_m)
        self._rng = np.random.default_rng(seed)
        self._noise: list[list[float]] = []
        self._k = 0
        self._cones = [(math.radians(cfg.fov_half_angle_deg), cfg.range_max_m)]
        if cfg.near_range_m > 0:
            self._cones.append((math.radians(cfg.near_fov_half_angle_deg), cfg.near_range_m))
        self._reach = max(r for _, r in self._cones)
        # what the scene kernel (estimation._native) needs of this radar, as plain floats
        self._geometry = (self.mount_x_m, float(self._reach), float(cfg.path_half_width_m),
                          float(cfg.course_min_speed_mps)) + tuple(
            v for half, reach in self._cones
            for v in (half, float(reach), math.cos(half), math.sin(half)))
        self._sig = (cfg.sigma_range_m, cfg.sigma_range_rate_mps,
                     math.radians(cfg.sigma_azimuth_deg))
        self.calls = 0
        self.detections = 0
        self.dropouts = 0

    # ------------------------------------------------------------------ public
    def measure(self, ego: Pose, targets: Sequence[Target]) -> RadarReturn | None:
        """The noisy return of the in-path car nearest to ``ego``'s radar, or ``None``.

        Parameters
        ----------
        ego : sequence of 6 floats
            True state ``[X, Y, φ, v_x, v_y, ω]`` of the car carrying the radar.
        targets : sequence of Target
            The other cars of the true scene (the ego itself must not be among them).

        Returns
        -------
        RadarReturn or None
            ``None`` when no car is in view and in path, or on a missed detection.
        """
        self.calls += 1
        return self._noisy(self._draw(), self.true_return(ego, targets))

    def _noisy(self, noise: list[float], hit) -> RadarReturn | None:
        """``hit`` (a true return, a ``(range, range rate, azimuth)`` tuple, or None) with
        this call's ``noise`` (:meth:`_draw`)."""
        if hit is None:
            return None
        if noise[0] < self.cfg.dropout_prob:
            self.dropouts += 1
            return None
        self.detections += 1
        cfg, (sr, sv, sa) = self.cfg, self._sig
        rng, rate, az = hit
        return RadarReturn(max(rng + cfg.range_bias_m + sr * noise[1], 0.0),
                           rate + cfg.range_rate_bias_mps + sv * noise[2],
                           az + sa * noise[3])

    def true_return(self, ego: Pose, targets: Sequence[Target]) -> RadarReturn | None:
        """The noise-free return (same selection and geometry as :meth:`measure`).

        The cars are taken nearest first by a lower bound of their range (the distance
        to the body's centre less its half-diagonal), and the search stops once that bound
        passes the nearest return found: the farther cars cannot be nearer. Among equally
        near returns the first car of ``targets`` is taken, as a plain scan would.
        """
        X, Y, phi, vx, vy, om = (float(v) for v in ego)
        c, s = math.cos(phi), math.sin(phi)
        mx = self.mount_x_m
        xs, ys = X + c * mx, Y + s * mx
        reach = self._reach
        ahead = []   # (lower bound of the range, order, target in the sensor frame)
        for k, tgt in enumerate(targets):
            Xt, Yt, pt, vxt, vyt, omt = (float(v) for v in tgt.state)
            dx, dy = Xt - xs, Yt - ys
            xc, yc = c * dx + s * dy, -s * dx + c * dy   # target CoG in the sensor frame
            hl, hw = 0.5 * float(tgt.length_m), 0.5 * float(tgt.width_m)
            rb = _norm(hl, hw)
            # Cheap rejections first: entirely behind the sensor, or beyond every cone.
            lower = _norm(xc, yc) - rb
            if xc + rb <= 0.0 or lower > reach:
                continue
            ahead.append((lower, k, (xc, yc, pt, vxt, vyt, omt, hl, hw)))
        ahead.sort()
        return self._nearest(ahead, phi, vx, vy, om)

    def _nearest(self, ahead, phi: float, vx: float, vy: float,
                 om: float) -> RadarReturn | None:
        """The noise-free return of the nearest in-path car among the candidates ``ahead``
        of an ego at heading ``phi`` with ``vx, vy, om``: an iterable of ``(lower bound
        of its range, order, (x, y, φ, v_x, v_y, ω, half length, half width))``, position
        in the sensor frame, holding every car that may be in view, sorted by the bound
        (then the order); it is read only up to the first bound past the nearest return."""
        kappa = om / max(vx, self.cfg.course_min_speed_mps)
        mx = self.mount_x_m
        best: tuple[float, int, float, float, tuple] | None = None
        for lower, k, (xc, yc, pt, vxt, vyt, omt, hl, hw) in ahead:
            # the bound is of the exact distance; 1e-9 relative covers its rounding
            if best is not None and lower - 1e-9 * (1.0 + abs(lower)) > best[0]:
                break
            dpsi = pt - phi
            ct, st = math.cos(dpsi), math.sin(dpsi)
            if not self._in_path(xc, yc, dpsi, hl, hw, kappa):
                continue
            near = _nearest_in_fov(xc, yc, ct, st, hl, hw, self._cones)
            if near is None:
                continue
            if best is None or near[0] < best[0] or (near[0] == best[0] and k < best[1]):
                best = (near[0], k, near[1], near[2], (xc, yc, ct, st, vxt, vyt, omt))
        if best is None:
            return None
        rng, _, px, py, (xc, yc, ct, st, vxt, vyt, omt) = best
        if rng > 0.0:
            ux, uy = px / rng, py / rng
        else:  # bodies overlap: the boresight is as good a line of sight as any
            ux, uy = 1.0, 0.0
        # Inertial velocities expressed in sensor axes (a rotation commutes with ω × r).
        rx, ry = px - xc, py - yc
        vtx = vxt * ct - vyt * st - omt * ry
        vty = vxt * st + vyt * ct + omt * rx
        vsx, vsy = vx, vy + om * mx
        rate = (vtx - vsx) * ux + (vty - vsy) * uy
        return RadarReturn(rng, rate, math.atan2(py, px))

    # ------------------------------------------------------------------ internals
    def _in_path(self, xc: float, yc: float, dpsi: float, hl: float, hw: float,
                 kappa: float) -> bool:
        """Whether the body overlaps the corridor around the course circle of curvature
        ``kappa`` [1/m] through the sensor (signed distance in its stable form, exact for
        any κ including 0; the body's extent normal to the course is its support width)."""
        e = (2.0 * yc - kappa * (xc * xc + yc * yc)) / (
            1.0 + _norm(kappa * xc, 1.0 - kappa * yc))
        rel = dpsi - math.atan2(kappa * xc, 1.0 - kappa * yc)
        extent = abs(math.sin(rel)) * hl + abs(math.cos(rel)) * hw
        return abs(e) <= self.cfg.path_half_width_m + extent

    def _draw(self) -> list[float]:
        """This call's four noise numbers: a uniform (dropout) and three standard normals."""
        if self._k >= len(self._noise):
            block = np.empty((_NOISE_BLOCK, 4))
            block[:, 0] = self._rng.random(_NOISE_BLOCK)
            block[:, 1:] = self._rng.standard_normal((_NOISE_BLOCK, 3))
            self._noise, self._k = block.tolist(), 0  # Python floats: cheap to index
        row = self._noise[self._k]
        self._k += 1
        return row


# Slack [m] of the array form of true_return's rejections (its hypot may differ from
# _norm in the last place): it keeps a few more candidates, never fewer.
_SCENE_SLACK_M = 1e-6


def scene_returns(radars: Sequence["Radar | None"], states: Sequence[Pose],
                  bodies: Sequence[tuple[float, float]]) -> list[RadarReturn | None]:
    """Every car's :meth:`Radar.measure` on one true scene.

    Parameters
    ----------
    radars : sequence of Radar or None
        Car ``i``'s radar (None: a car without one, e.g. the leader).
    states : sequence of 6-vectors
        Every car's true state ``[X, Y, φ, v_x, v_y, ω]``.
    bodies : sequence of (length [m], width [m])
        Every car's body rectangle.

    Returns
    -------
    list
        Car ``i``'s return (None without a radar, nothing in view, or a dropout): what
        ``radars[i].measure(states[i], [Target(states[j], *bodies[j]) for j ≠ i])``
        returns, draw for draw. From :data:`SCENE_ARRAY_MIN_CARS` cars on, the first
        stage of :meth:`Radar.true_return` runs as array operations over all pairs
        (:func:`_scene_returns_arrays`): a radar of 150 m in a long platoon with a car
        every 15 m has ≈ 20 cars around it, and the loop's Python iterations cost ≈ 2 µs
        each, so its cost per car would grow with the platoon; below, that call itself
        (fewer array operations than cars are cheaper as a loop). With a C compiler
        every :meth:`Radar.true_return` of the scene is one call of a native kernel
        instead, at every size (:mod:`._native`: the Python path's operations, its
        numbers bit for bit; in the 5-car closed loop the radars' ≈ 18 µs per car and
        step became ≈ 4), and only the noise is added here.
    """
    hits = _native.true_returns(states, bodies,
                                [None if r is None else r._geometry for r in radars])
    if hits is not None:
        out: list[RadarReturn | None] = [None] * len(hits)
        for i, r in enumerate(radars):
            if r is not None:
                r.calls += 1
                out[i] = r._noisy(r._draw(), hits[i])
        return out
    n = len(states)
    if n >= SCENE_ARRAY_MIN_CARS:
        return _scene_returns_arrays(radars, states, bodies)
    poses = [[float(v) for v in st] for st in states]
    targets = [Target(p, b[0], b[1]) for p, b in zip(poses, bodies)]
    return [None if r is None else r.measure(poses[i], targets[:i] + targets[i + 1:])
            for i, r in enumerate(radars)]


SCENE_ARRAY_MIN_CARS = 9
"""From this many cars on, :func:`scene_returns` without the native kernel uses array
operations (measured: the same cost per car at 8 cars, 9 against 18 µs at 20, 9 against
26 at 30)."""


def _scene_returns_arrays(radars, states, bodies) -> list[RadarReturn | None]:
    """:func:`scene_returns` with the first stage of :meth:`Radar.true_return`, each car's
    position in each sensor's frame and the rejection of cars entirely behind the sensor
    or beyond its reach, as array operations over all pairs: the same floating-point
    operations for the positions it passes on, the rejection with
    :data:`_SCENE_SLACK_M` of slack (a superset of the loop's candidates, which the
    selection rejects as the loop would), the candidates in the loop's order, each built
    only when the selection reads it."""
    n = len(states)
    out: list[RadarReturn | None] = [None] * n
    ids = [i for i, r in enumerate(radars) if r is not None]
    if not ids:
        return out
    poses = [[float(v) for v in st] for st in states]
    P = np.array(poses)
    half = 0.5 * np.asarray(bodies, dtype=float).reshape(n, 2)
    hl, hw = half[:, 0].tolist(), half[:, 1].tolist()
    rb = np.hypot(half[:, 0], half[:, 1])
    c = np.array([math.cos(poses[i][2]) for i in ids])
    s = np.array([math.sin(poses[i][2]) for i in ids])
    mx = np.array([radars[i].mount_x_m for i in ids])
    xs = P[ids, 0] + c * mx   # the sensor, as true_return: X + c·mx
    ys = P[ids, 1] + s * mx
    dx = P[None, :, 0] - xs[:, None]
    dy = P[None, :, 1] - ys[:, None]
    xc = c[:, None] * dx + s[:, None] * dy   # as true_return: c·dx + s·dy, (−s)·dx + c·dy
    yc = (-s)[:, None] * dx + c[:, None] * dy
    lower = np.hypot(xc, yc) - rb[None, :]
    reach = np.array([radars[i]._reach for i in ids])
    keep = (xc + rb[None, :] > -_SCENE_SLACK_M) & (lower <= reach[:, None] + _SCENE_SLACK_M)
    keep[np.arange(len(ids)), ids] = False   # not itself
    lower[~keep] = math.inf
    # each row's candidates by their bound, ties by car (a stable sort): true_return's order
    counts = keep.sum(axis=1)
    order = np.argsort(lower, axis=1, kind="stable")[:, :max(int(counts.max()), 1)]
    lower, xc, yc = (np.take_along_axis(a, order, axis=1).tolist() for a in (lower, xc, yc))
    order, counts = order.tolist(), counts.tolist()

    def candidates(row):
        lo, x, y, js = lower[row], xc[row], yc[row], order[row]
        for m in range(counts[row]):
            j = js[m]
            yield lo[m], j, (x[m], y[m], *poses[j][2:], hl[j], hw[j])

    for row, i in enumerate(ids):
        r = radars[i]
        r.calls += 1
        noise = r._draw()
        _, _, phi, vx, vy, om = poses[i]
        out[i] = r._noisy(noise, r._nearest(candidates(row), phi, vx, vy, om))
    return out


def _nearest_in_fov(xc: float, yc: float, ct: float, st: float, hl: float, hw: float,
                    cones) -> tuple[float, float, float] | None:
    """``(distance, x, y)`` of the nearest point of a body inside the field of view.

    The body is the rectangle of half-sizes ``hl``, ``hw`` centred at ``(xc, yc)`` and
    rotated by ``(ct, st) = (cos, sin)`` of its heading, all in the sensor frame; the field
    of view is the union of the sectors ``(half_angle [rad], range [m])`` in ``cones``.
    ``None`` when no part of the body is inside.
    """
    # Sensor origin in the body frame, and the body's nearest point to it.
    qx, qy = -(ct * xc + st * yc), st * xc - ct * yc
    nx, ny = min(max(qx, -hl), hl), min(max(qy, -hw), hw)
    px, py = xc + ct * nx - st * ny, yc + st * nx + ct * ny
    d0 = _norm(px, py)
    best = None
    for half, reach in cones:
        if d0 == 0.0 or (px > 0.0 and abs(math.atan2(py, px)) <= half):
            cand = (d0, px, py)
        else:  # the minimum sits on a cone edge: the nearer edge's entry into the body
            cand = None
            for sgn in (1.0, -1.0):
                ux, uy = math.cos(half), sgn * math.sin(half)
                t = _ray_entry(qx, qy, ct * ux + st * uy, -st * ux + ct * uy, hl, hw)
                if t is not None and (cand is None or t < cand[0]):
                    cand = (t, t * ux, t * uy)
        if cand is not None and cand[0] <= reach and (best is None or cand[0] < best[0]):
            best = cand
    return best


def _ray_entry(qx: float, qy: float, dx: float, dy: float, hl: float, hw: float) -> float | None:
    """Smallest ``t ≥ 0`` with ``q + t d`` in the box ``|x| ≤ hl, |y| ≤ hw`` (slab test)."""
    lo, hi = 0.0, math.inf
    for q, d, h in ((qx, dx, hl), (qy, dy, hw)):
        if abs(d) < 1e-15:
            if abs(q) > h:
                return None
            continue
        t1, t2 = (-h - q) / d, (h - q) / d
        if t1 > t2:
            t1, t2 = t2, t1
        lo, hi = max(lo, t1), min(hi, t2)
        if lo > hi:
            return None
    return lo


__all__ = ["Pose", "Radar", "RadarConfig", "RadarReturn", "Target", "scene_returns",
           "SCENE_ARRAY_MIN_CARS"]
