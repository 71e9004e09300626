"""A named multi-lane carriageway: lanes, lane references, lane-change references.

The carriageway centre line is a :class:`~platoonmpc.road.centerline.Centerline` whose
corridor is the whole carriageway. Lanes are indexed from the right (0 = rightmost) and
offset from the centre line along its left normal. A lane reference is the lane centre as
its own arc-length path, its corridor the lane: the border points ``p_L``, ``p_R`` that
the lane-keeping slab constraints of Section III-B 2) are built from. The obstacle-induced
lane change of Section IV-A 2) replaces the tracked reference by
:meth:`Road.lane_change_reference`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..errors import ConfigError
from .centerline import Centerline

STRAIGHT_CURVATURE = 1.0 / 3000.0
"""|κ| [1/m] below which a stretch counts as straight in :meth:`Road.info` (R > 3 km)."""


@dataclass(frozen=True)
class MergeArea:
    """Where a second branch joins the carriageway (metadata for plots and scenarios).

    Attributes
    ----------
    side : str
        ``"right"`` or ``"left"``: the side of the carriageway the branch joins from.
    s_start, s_end : float
        Carriageway progress [m] of the merge area (the branch runs alongside).
    branch_xy : ndarray, shape (k, 2)
        Polyline [m] of the merging branch's centre line.
    """

    side: str
    s_start: float
    s_end: float
    branch_xy: np.ndarray


def smoothstep5(x: np.ndarray) -> np.ndarray:
    """Quintic smoothstep ``10x³ − 15x⁴ + 6x⁵`` on [0, 1] (clamped outside).

    Zero first and second derivatives at both ends, so an offset blended with it keeps
    the path's curvature continuous; max slope 15/8, max |second derivative| 10/√3,
    max |third derivative| 60.
    """
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


def offset_path(base: Centerline, offset: Callable[[np.ndarray], np.ndarray],
                sigma: np.ndarray, **kwargs) -> tuple[Centerline, np.ndarray]:
    """Path ``c(σ) + d(σ) n(σ)`` offset from ``base``, as its own arc-length path.

    Parameters
    ----------
    base : Centerline
        Reference path (e.g. the carriageway centre line).
    offset : callable
        Lateral offset d(σ) [m], left positive, vectorised.
    sigma : ndarray
        Base progress values [m] sampled to build the new path's waypoints.
    **kwargs
        Passed to :class:`Centerline` (``closed``, corridor widths).

    Returns
    -------
    path : Centerline
    s_at_sigma : ndarray
        The new path's arc length [m] at each sample ``sigma``.
    """
    f = base.frame(sigma)
    pts = f.xy + offset(sigma)[:, None] * f.normal
    path = Centerline(pts, **kwargs)
    return path, path.waypoint_s


class _LaneChangeCorridor:
    """Corridor of a lane-change reference: source lane, both lanes, target lane."""

    def __init__(self, s_ref, d_ref, s_a, s_b, off_from, off_to, half):
        self._s, self._d = s_ref, d_ref
        self._s_a, self._s_b = s_a, s_b
        self._bounds = (off_from - half, off_from + half, min(off_from, off_to) - half,
                        max(off_from, off_to) + half, off_to - half, off_to + half)

    def _edges(self, s):
        lo_f, hi_f, lo_u, hi_u, lo_t, hi_t = self._bounds
        before, after = s < self._s_a, s > self._s_b
        lo = np.where(before, lo_f, np.where(after, lo_t, lo_u))
        hi = np.where(before, hi_f, np.where(after, hi_t, hi_u))
        return lo, hi, np.interp(s, self._s, self._d)

    def left(self, s: np.ndarray) -> np.ndarray:
        lo, hi, d = self._edges(s)
        return hi - d

    def right(self, s: np.ndarray) -> np.ndarray:
        lo, hi, d = self._edges(s)
        return d - lo


class Road:
    """A named carriageway with ``lanes`` lanes of ``lane_width`` [m].

    Parameters
    ----------
    name : str
        Road name (bundled roads: the file stem).
    centerline : Centerline
        Carriageway centre line; its corridor is replaced by the carriageway
        (``lanes * lane_width / 2`` on each side).
    lanes : int
        Number of lanes, indexed 0 = rightmost.
    lane_width : float
        Lane width [m] (3.6 m on the GRA-A90 section, paper Section IV).
    merge : MergeArea, optional
        Merging branch, if any.
    description : str
        Free text (provenance of the geometry).
    """

    def __init__(self, name: str, centerline: Centerline, *, lanes: int = 1,
                 lane_width: float = 3.6, merge: MergeArea | None = None,
                 description: str = "") -> None:
        if lanes < 1 or lane_width <= 0.0:
            raise ConfigError(f"road {name!r}: need lanes >= 1 and lane_width > 0 m "
                              f"(got {lanes}, {lane_width})")
        half = 0.5 * lanes * lane_width
        self._name = name
        self._centerline = centerline.with_corridor(half, half)
        self._lanes = int(lanes)
        self._lane_width = float(lane_width)
        self._merge = merge
        self._description = description
        self._lane_refs: dict[int, Centerline] = {}

    name = property(lambda self: self._name, doc="Road name.")
    centerline = property(lambda self: self._centerline,
                          doc="Carriageway centre line (corridor = carriageway).")
    lanes = property(lambda self: self._lanes, doc="Number of lanes (0 = rightmost).")
    lane_width = property(lambda self: self._lane_width, doc="Lane width [m].")
    merge = property(lambda self: self._merge, doc="Merge area metadata, or None.")
    description = property(lambda self: self._description, doc="Provenance text.")

    @property
    def length(self) -> float:
        """Carriageway length [m]."""
        return self._centerline.length

    def __repr__(self) -> str:
        return (f"Road({self._name!r}, length={self.length:.1f} m, lanes={self._lanes}, "
                f"lane_width={self._lane_width} m)")

    # ------------------------------------------------------------------ lanes
    def _check_lane(self, i: int) -> int:
        if not 0 <= int(i) < self._lanes:
            raise ConfigError(f"lane {i} does not exist on road {self._name!r} "
                              f"(lanes 0..{self._lanes - 1}, 0 = rightmost)")
        return int(i)

    def lane_offset(self, i: int) -> float:
        """Offset [m] of lane ``i``'s centre from the centre line, left positive."""
        return (self._check_lane(i) - 0.5 * (self._lanes - 1)) * self._lane_width

    def lane_borders(self, s, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Left and right border points [m] of lane ``i`` at carriageway progress s [m]."""
        off = self.lane_offset(i)
        f = self._centerline.frame(s)
        half = 0.5 * self._lane_width
        return f.xy + (off + half) * f.normal, f.xy + (off - half) * f.normal

    def _sigma_samples(self, closed: bool) -> np.ndarray:
        """Carriageway progress samples [m] used to build offset paths (the knots)."""
        knots = self._centerline.knots
        return knots[:-1] if closed else knots

    def lane_reference(self, i: int) -> Centerline:
        """Lane ``i``'s centre as an arc-length path; corridor = the lane (cached)."""
        i = self._check_lane(i)
        if i not in self._lane_refs:
            off, half = self.lane_offset(i), 0.5 * self._lane_width
            closed = self._centerline.closed
            self._lane_refs[i] = offset_path(
                self._centerline, lambda sig: np.full_like(sig, off),
                self._sigma_samples(closed), closed=closed,
                left_width=half, right_width=half)[0]
        return self._lane_refs[i]

    def lane_change_reference(self, lane_from: int, lane_to: int, s_start: float,
                              length: float) -> Centerline:
        """Reference path for a lane change from ``lane_from`` to ``lane_to``.

        The lateral offset from the carriageway centre line is blended with a quintic
        smoothstep (:func:`smoothstep5`), so curvature and its rate stay continuous and
        bounded: on a straight, ``|κ| ≤ Δd·10/(√3 ℓ²)`` and ``|dκ/ds| ≤ 60 Δd/ℓ³`` for a
        lateral shift Δd over ℓ.

        Parameters
        ----------
        lane_from, lane_to : int
            Source and target lanes (0 = rightmost), different.
        s_start : float
            Start of the manoeuvre [m], measured along ``lane_reference(lane_from)``.
        length : float
            Length of the manoeuvre [m] along the source lane; ``s_start + length`` must
            not exceed the source lane's length.

        Returns
        -------
        Centerline
            Open path, equal to ``lane_reference(lane_from)`` (same point for the same s,
            to 1e-7 m, and 1e-5 m in the last 10 m where the spline fit already feels the
            manoeuvre) before ``s_start``, then the transition, then the target lane's centre (its s
            then differs from ``lane_reference(lane_to)``'s by a constant). Its corridor
            is the source lane before, both lanes during, and the target lane after the
            manoeuvre.
        """
        src = self.lane_reference(lane_from)
        off_to = self.lane_offset(lane_to)
        off_from = self.lane_offset(lane_from)
        if lane_from == lane_to:
            raise ConfigError("lane change needs two different lanes")
        if not (s_start >= 0.0 and length > 0.0 and s_start + length <= src.length):
            raise ConfigError(f"lane change [{s_start}, {s_start} + {length}] m does not fit "
                              f"in lane {lane_from} of length {src.length:.1f} m")
        ends = src.position(np.array([s_start, s_start + length]))
        sig_a, sig_b = self._centerline.project(ends, np.array([s_start, s_start + length])).s
        if self._centerline.closed and sig_b < sig_a:
            sig_b += self._centerline.length

        def offset(sig):
            return off_from + (off_to - off_from) * smoothstep5((sig - sig_a) / (sig_b - sig_a))

        sigma = self._sigma_samples(closed=False)
        path, s_at = offset_path(self._centerline, offset, sigma, closed=False)
        corridor = _LaneChangeCorridor(s_at, offset(sigma), s_start,
                                       float(np.interp(sig_b, sigma, s_at)),
                                       off_from, off_to, 0.5 * self._lane_width)
        return path.with_corridor(corridor.left, corridor.right)

    # ------------------------------------------------------------------ summary
    def info(self) -> dict[str, Any]:
        """Summary for ``platoonmpc road info`` (JSON-serialisable; lengths in m).

        Keys: ``name, description, length_m, closed, lanes, lane_width_m, width_m,
        min_radius_m`` (None if straight), ``heading_change_deg``, ``curves`` (stretches
        with R < 3 km: ``s_start_m, s_end_m, min_radius_m, max_radius_m,
        heading_change_deg``), ``merge`` (``side, s_start_m, s_end_m`` or None),
        ``max_speed_error`` (``max | |dp/ds| − 1 |`` of the fit).
        """
        c = self._centerline
        s = c.knots
        kappa = c.curvature(s)
        head = c.heading(s)
        k_max = float(np.max(np.abs(kappa)))
        merge = None
        if self._merge is not None:
            merge = {"side": self._merge.side, "s_start_m": self._merge.s_start,
                     "s_end_m": self._merge.s_end}
        return {
            "name": self._name,
            "description": self._description,
            "length_m": round(c.length, 3),
            "closed": c.closed,
            "lanes": self._lanes,
            "lane_width_m": self._lane_width,
            "width_m": round(self._lanes * self._lane_width, 3),
            "min_radius_m": round(1.0 / k_max, 2) if k_max > 1e-9 else None,
            "heading_change_deg": round(float(np.degrees(head[-1] - head[0])), 2),
            "curves": _curves(s, kappa, head),
            "merge": merge,
            "max_speed_error": float(f"{c.speed_error:.3g}"),
        }


def _curves(s: np.ndarray, kappa: np.ndarray, head: np.ndarray) -> list[dict[str, float]]:
    """Contiguous stretches with |κ| ≥ STRAIGHT_CURVATURE."""
    curved = np.abs(kappa) >= STRAIGHT_CURVATURE
    edges = np.flatnonzero(np.diff(np.concatenate([[0], curved.astype(int), [0]])))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        k = np.abs(kappa[a:b])
        out.append({
            "s_start_m": round(float(s[a]), 1), "s_end_m": round(float(s[b - 1]), 1),
            "min_radius_m": round(float(1.0 / k.max()), 2),
            "max_radius_m": round(float(1.0 / k.min()), 2),
            "heading_change_deg": round(float(np.degrees(head[b - 1] - head[a])), 2),
        })
    return out
