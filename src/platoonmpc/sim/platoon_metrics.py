"""Platoon run metrics: body collisions between any two cars, gaps, spacing errors, TTC.

Input of a platoon run is ``logs``, one dict of equal-length arrays per car (index 0 the
leader at the front, then the followers in order), with at least ``"t"`` [s], ``"X"``,
``"Y"`` [m], ``"phi"`` [rad] (true CoG pose), ``"vx"`` [m/s] and ``"s"`` [m], the CoG's
progress along the platoon's common reference path (Section II, eq. 2; Section IV). The
body of car ``i`` is ``bodies[i] = (length_m, width_m)``, CoG at the body centre, as
:func:`platoonmpc.sim.metrics.body_corners` assumes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .metrics import body_corners

#: Interiors must intersect by more than this [m] on every separating axis to count as an
#: overlap, so bodies that merely touch (up to round-off of the pose) are not a collision.
OVERLAP_TOL_M = 1e-9

# Pair-steps per broad-phase chunk: bounds the temporaries (a few × 2 MB per array, and
# the narrow phase's gathered corners) whatever the number of cars.
_CHUNK = 1 << 18

# Closing speeds at or below this [m/s] are finite-difference round-off of ṡ, not closing.
_CLOSING_TOL_MPS = 1e-9

# An RMS spacing error at or below this [m] is "no error" for the string-stability ratio.
_ZERO_RMS_M = 1e-9


def _edge_axes(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit edge directions (n, 2, 2) of rectangles (n, 4, 2), and which are non-degenerate.

    The three vectors from corner 0 to the others are two edges and a diagonal (the
    longest); dropping the diagonal makes the result independent of the corner order.
    """
    v = c[:, 1:, :] - c[:, :1, :]
    l2 = np.einsum("nkd,nkd->nk", v, v)
    keep = np.arange(3)[None, :] != np.argmax(l2, axis=1)[:, None]
    e = v[keep].reshape(-1, 2, 2)
    norm = np.linalg.norm(e, axis=-1)
    ok = norm > 0
    return e / np.where(ok, norm, 1.0)[..., None], ok


def rectangles_overlap(ca: np.ndarray, cb: np.ndarray) -> np.ndarray:
    """Whether pairs of oriented rectangles overlap (separating-axis theorem), vectorised.

    Parameters
    ----------
    ca, cb : ndarray, shape (n, 4, 2)
        Corner points [m] of ``n`` rectangles each, in any corner order (for instance
        from :func:`~platoonmpc.sim.metrics.body_corners`).

    Returns
    -------
    ndarray of bool, shape (n,)
        ``True`` where rectangle ``ca[k]`` and ``cb[k]`` overlap.

    Notes
    -----
    Two convex polygons are disjoint iff their projections on one of their edge normals
    are disjoint; for rectangles the edge normals are the edge directions, four axes per
    pair. The penetration on an axis is the length [m] of the intersection of the two
    projected intervals; the rectangles overlap iff the penetration exceeds
    :data:`OVERLAP_TOL_M` (1e-9 m) on all four axes. Touching along an edge or at a
    corner (penetration 0, or round-off of it) is therefore *not* an overlap; only
    interiors that intersect beyond 1e-9 m are. A degenerate (zero-length) edge gives
    no axis. Rows with NaN corners are reported as not overlapping.
    """
    ca = np.asarray(ca, dtype=float)
    cb = np.asarray(cb, dtype=float)
    if ca.ndim != 3 or ca.shape[1:] != (4, 2) or ca.shape != cb.shape:
        raise ValueError(f"corners must both have shape (n, 4, 2), got {ca.shape} and {cb.shape}")
    ea, oka = _edge_axes(ca)
    eb, okb = _edge_axes(cb)
    axes = np.concatenate([ea, eb], axis=1)  # (n, 4, 2)
    pa = np.einsum("nkd,npd->nkp", axes, ca)  # projections (n, axis, corner)
    pb = np.einsum("nkd,npd->nkp", axes, cb)
    depth = np.minimum(pa.max(-1), pb.max(-1)) - np.maximum(pa.min(-1), pb.min(-1))
    depth = np.where(np.concatenate([oka, okb], axis=1), depth, np.inf)
    return np.all(depth > OVERLAP_TOL_M, axis=1)


def _stack(logs: Sequence[dict], key: str) -> np.ndarray:
    """Array (cars, steps) of ``key`` from every car's log; all logs the same length."""
    try:
        rows = [np.asarray(log[key], dtype=float).reshape(-1) for log in logs]
    except KeyError:
        raise ValueError(f"every car's log needs the key {key!r}") from None
    if len({r.size for r in rows}) != 1:
        raise ValueError(f"logs[*][{key!r}] differ in length: {[r.size for r in rows]}")
    return np.stack(rows)


def _bodies(bodies: Sequence, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Lengths and widths [m] of the ``n`` car bodies, validated."""
    b = np.asarray(bodies, dtype=float)
    if b.shape != (n, 2):
        raise ValueError(f"bodies must be {n} (length_m, width_m) pairs, got shape {b.shape}")
    if not np.all(b > 0):
        raise ValueError(f"body lengths and widths must be > 0 m, got {b.tolist()}")
    return b[:, 0], b[:, 1]


def _first_contacts(logs: Sequence[dict], bodies: Sequence):
    """Pairs ``(i, j)``, ``i < j``, whose bodies overlap at some step, and the first step.

    Broad phase: a pair-step is tested only if the CoG distance is at most the sum of the
    half-diagonals (otherwise the circumscribed circles, hence the bodies, are apart).
    """
    if len(logs) == 0:
        raise ValueError("logs is empty: a platoon run has at least one car")
    X, Y, phi = (_stack(logs, k) for k in ("X", "Y", "phi"))
    n, m = X.shape
    L, W = _bodies(bodies, n)
    corners = np.stack([body_corners(X[k], Y[k], phi[k], L[k], W[k]) for k in range(n)])
    reach2 = (0.5 * np.hypot(L[:, None], W[:, None]) + 0.5 * np.hypot(L, W)) ** 2
    ii, jj = np.triu_indices(n, 1)
    first = np.full(ii.size, -1, dtype=np.int64)
    per_chunk = max(1, _CHUNK // max(m, 1))
    for start in range(0, ii.size, per_chunk):
        a, b = ii[start:start + per_chunk], jj[start:start + per_chunk]
        d2 = (X[b] - X[a]) ** 2 + (Y[b] - Y[a]) ** 2
        pc, sc = np.nonzero(d2 <= reach2[a, b][:, None])  # NaN poses fall out here
        if pc.size == 0:
            continue
        hit = rectangles_overlap(corners[a[pc], sc], corners[b[pc], sc])
        pc, sc = pc[hit], sc[hit]
        # np.nonzero is row-major, so each pair's steps come in increasing order.
        pairs, idx = np.unique(pc, return_index=True)
        first[start + pairs] = sc[idx]
    hit = first >= 0
    return ii[hit], jj[hit], first[hit]


def count_collisions(logs: Sequence[dict], bodies: Sequence) -> int:
    """Number of car pairs whose body rectangles overlap at any step of the run.

    Every pair is checked, not only neighbours (after a lane change a car can hit one two
    places ahead). A pair in contact over many steps counts once.

    Parameters
    ----------
    logs : list of dict
        One log per car with ``"X"``, ``"Y"`` [m] and ``"phi"`` [rad] (CoG pose), all the
        same length.
    bodies : sequence of (float, float)
        ``(length_m, width_m)`` of each car [m], CoG at the body centre.

    Returns
    -------
    int
        Colliding pairs; overlap as in :func:`rectangles_overlap` (beyond 1e-9 m).

    Notes
    -----
    A broad phase skips pair-steps whose CoG distance exceeds the sum of the two bodies'
    half-diagonals; only the rest reach the vectorised separating-axis test. 100 cars ×
    600 steps (4950 pairs) take about 0.03 s in a 14 m-gap platoon (0.2 s when
    every car overlaps the two cars behind it).
    """
    return int(_first_contacts(logs, bodies)[0].size)


def collision_events(logs: Sequence[dict], bodies: Sequence) -> list[dict]:
    """First contact of every colliding pair, in order of time.

    Parameters
    ----------
    logs, bodies
        As in :func:`count_collisions`; the logs also need ``"t"`` [s].

    Returns
    -------
    list of dict
        ``{"t": float [s], "cars": (i, j)}`` with ``i < j``, one per colliding pair,
        sorted by ``t`` then by pair; JSON-serialisable (the tuple becomes a list).
    """
    i, j, k = _first_contacts(logs, bodies)
    t = _stack(logs, "t")[0]
    order = np.lexsort((j, i, k))
    return [{"t": float(t[k[o]]), "cars": (int(i[o]), int(j[o]))} for o in order]


def _num(x) -> float | None:
    """Python float, or ``None`` for NaN/inf (JSON has neither)."""
    x = float(x)
    return x if np.isfinite(x) else None


def spacing_errors(logs: Sequence[dict], d0: float) -> np.ndarray:
    """Spacing errors ``e_i = (s_{i-1} - s_i) - d0`` [m], shape (followers, steps): row
    ``i - 1`` is follower ``i``'s along-path CoG gap to its predecessor minus ``d0``."""
    S = _stack(logs, "s")
    return S[:-1] - S[1:] - d0


def string_stability_ratio(e: np.ndarray) -> float | None:
    """The largest ``‖e_i‖₂ / ‖e_{i-1}‖₂`` over followers ``i >= 2`` of errors ``e``
    (followers × steps, as :func:`spacing_errors`), > 1 meaning amplification down the
    string; ``None`` with fewer than two followers. A predecessor with RMS error at most
    1e-9 m has nothing to amplify, so that pair is skipped; ``None`` if every pair is.
    """
    e = np.asarray(e, dtype=float)
    if e.ndim != 2 or e.shape[0] < 2 or e.shape[1] == 0:
        return None
    rms = np.sqrt(np.mean(e**2, axis=1))
    num, den = rms[1:], rms[:-1]  # ‖·‖₂ ratios equal RMS ratios (same sample count)
    ok = den > _ZERO_RMS_M
    return _num(np.max(num[ok] / den[ok])) if ok.any() else None


def platoon_metrics(logs: Sequence[dict], bodies: Sequence, d0: float, d_safe: float,
                    dt: float, final_window_s: float = 10.0) -> dict:
    """The platoon part of ``metrics.json``: collisions, gaps, spacing errors, TTC.

    Parameters
    ----------
    logs : list of dict
        One log per car, leader first, with ``"t"`` [s], ``"X"``, ``"Y"`` [m], ``"phi"``
        [rad] and ``"s"`` [m] (CoG progress along the common path), all the same length.
    bodies : sequence of (float, float)
        ``(length_m, width_m)`` of each car [m].
    d0 : float
        Spacing offset of the constant-gap policy [m] (eq. 2; 14 m in Section IV-A).
    d_safe : float
        Safety distance of the rear-end constraint [m] (Section III-C.3), reported as is.
    dt : float
        Control period [s], the spacing of the samples, for the finite differences of ṡ.
    final_window_s : float
        Length [s] of the final window of ``spacing_error_final_max_m``.

    Returns
    -------
    dict
        ``cars``; ``collisions`` (:func:`count_collisions`); ``min_gap_cog_m``, the least
        along-path gap ``s_{i-1} - s_i`` over followers and steps [m], with the follower
        ``min_gap_cog_car`` and time ``min_gap_cog_t_s`` [s] where it occurs;
        ``min_gap_bumper_m``, the least CoG gap minus ``(L_{i-1} + L_i)/2`` [m];
        ``d_safe_m``; ``spacing_error_rms_m`` and ``spacing_error_max_m``, one per
        follower, of ``e_i = (s_{i-1} - s_i) - d0`` (max of ``|e_i|``) [m];
        ``spacing_error_final_max_m``, max ``|e_i|`` over the samples with
        ``t >= t_end - final_window_s`` (1e-9 s tolerance; the whole run if it is
        shorter), all followers [m]; ``string_stability_ratio``; ``min_ttc_s``.
        With a single car the gap, error and TTC entries are ``None`` (lists empty).
        Values are Python ints, floats, lists or ``None`` (never NaN or inf).

    Notes
    -----
    ``string_stability_ratio`` is :func:`string_stability_ratio` of the run's spacing
    errors (the ℓ2 norms over the run). With noisy self-sensing every car adds its own
    estimation noise to its gap, so the ratio then also measures how those floors add up
    along the string; :mod:`platoonmpc.sim.string_stability` measures the manoeuvre's
    propagation alone.

    ``min_ttc_s`` is the least ``bumper gap / (ṡ_i - ṡ_{i-1})`` over followers and steps
    with a closing speed above 1e-9 m/s (round-off of ṡ); ṡ by central differences of
    ``s`` (one-sided at the ends). A bumper gap <= 0 while closing (already in contact)
    gives 0. ``None`` if never closing or with fewer than two samples.
    """
    n = len(logs)
    collisions = count_collisions(logs, bodies)
    L, _ = _bodies(bodies, n)
    t = _stack(logs, "t")[0]
    S = _stack(logs, "s")
    out = {"cars": n, "collisions": collisions, "min_gap_cog_m": None,
           "min_gap_cog_car": None, "min_gap_cog_t_s": None, "min_gap_bumper_m": None,
           "d_safe_m": float(d_safe), "spacing_error_rms_m": [],
           "spacing_error_max_m": [], "spacing_error_final_max_m": None,
           "string_stability_ratio": None, "min_ttc_s": None}
    if n < 2 or S.shape[1] == 0:
        return out

    gap = S[:-1] - S[1:]  # row i-1 is follower i's gap to its predecessor [m]
    bumper = gap - 0.5 * (L[:-1] + L[1:])[:, None]
    if np.isfinite(gap).any():
        f, k = np.unravel_index(np.nanargmin(gap), gap.shape)
        out.update(min_gap_cog_m=_num(gap[f, k]), min_gap_cog_car=int(f + 1),
                   min_gap_cog_t_s=_num(t[k]), min_gap_bumper_m=_num(np.nanmin(bumper)))

    e = gap - d0  # spacing_errors(logs, d0), from the gap already at hand
    rms = np.sqrt(np.mean(e**2, axis=1))
    out["spacing_error_rms_m"] = [_num(r) for r in rms]
    out["spacing_error_max_m"] = [_num(v) for v in np.max(np.abs(e), axis=1)]
    final = t >= t[-1] - final_window_s - 1e-9
    out["spacing_error_final_max_m"] = _num(np.max(np.abs(e[:, final])))

    out["string_stability_ratio"] = string_stability_ratio(e)

    if S.shape[1] >= 2:
        sdot = np.gradient(S, dt, axis=1)
        closing = sdot[1:] - sdot[:-1]  # follower's ṡ minus its predecessor's [m/s]
        mask = closing > _CLOSING_TOL_MPS
        if mask.any():
            ttc = np.maximum(bumper[mask], 0.0) / closing[mask]
            out["min_ttc_s"] = _num(np.min(ttc))
    return out
