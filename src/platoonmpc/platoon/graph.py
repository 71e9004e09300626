"""The V2V communication graph and the cooperative progress reference (Section II-A).

The platoon's V2V layer is a directed graph G = (V, E, A): ``a_ij = 1`` when car ``i``
receives car ``j``'s messages, ``N_i = {j : a_ij = 1}``, and car ``i`` tracks the
neighbour-average progress of eq. (2),

    s_i^ref(k) = Σ_{j ∈ N_i} n_ij (s_j(k) + (j − i) d0),   Σ_j n_ij = 1, n_ij ≥ 0, n_ii = 0.

Conventions
-----------
* Cars are indexed ``0`` (the leader, at the front) … ``n − 1`` (the rear), so a car ahead
  has ``j < i`` and its term ``(j − i) d0`` is negative: car ``i`` aims ``(i − j) d0``
  behind car ``j``.
* The leader (row 0) has no neighbours: it follows an exogenous speed profile.
* Every follower receives from its predecessor ``i − 1``: the rear-end chance constraint
  (paper, Section III-B.3) needs the predecessor's reconstructed progress, so a graph
  without that link cannot drive the controller.

A custom matrix (``GraphConfig(topology="custom", weights=...)``) is read in one of two
ways, decided for the whole matrix so that a typo in one row is not silently repaired:
if every entry is exactly 0 or 1 it is an adjacency ``a_ij`` and each follower row is
normalised to equal weights ``1/|N_i|``; otherwise it is the weight matrix ``n_ij`` and
each follower row must sum to 1 within ``ROW_SUM_TOL`` (it is then divided by its sum so
that it sums to 1 to rounding). A 0/1 matrix whose rows already sum to 1 (e.g. ``pf``)
reads the same either way.

Beyond the paper, :func:`progress_reference` degrades gracefully when a neighbour's
message never arrived: it renormalises eq. (2) over the neighbours present.
"""

from __future__ import annotations

import operator
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, ValidationError, ValidationInfo, field_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from ..config import Frozen
from ..errors import ConfigError
from ..names import TOPOLOGIES

Topology = Literal["pf", "plf", "bd", "tpf", "a2a", "custom"]

ROW_SUM_TOL = 1e-9
"""Tolerance on ``|Σ_j n_ij − 1|`` for a follower row of a custom weight matrix."""

DEFAULT_LEADER_WEIGHT = 0.5
"""Leader share ``n_i0`` of a ``plf`` follower ``i ≥ 2`` when none is given."""

_PREDECESSOR_WHY = ("the rear-end constraint (paper, Section III-B.3) needs the "
                    "predecessor's reconstructed progress")


class GraphConfig(Frozen):
    """Which V2V topology the platoon uses, and its weights ``n_ij`` of eq. (2).

    ``pf``  predecessor following: ``n_i,i−1 = 1``.
    ``plf`` predecessor-leader following (the paper's operational regime, the default):
            car 1 listens to the leader only (also its predecessor, weight 1); car
            ``i ≥ 2`` to the leader (``leader_weight``) and to ``i − 1``
            (``1 − leader_weight``).
    ``bd``  bidirectional: ``i − 1`` and ``i + 1`` (the last car ``i − 1`` only), equal.
    ``tpf`` two-predecessor following: ``i − 1`` and ``i − 2`` (car 1 only car 0), equal.
    ``a2a`` all-to-all: every other car, equal weights.
    ``custom`` the matrix ``weights`` (n × n, row ``i`` = whom car ``i`` listens to).

    ``weights`` is accepted only with ``custom`` and ``leader_weight`` only with ``plf``
    (a value that would be ignored is an error). Build it with
    :func:`platoonmpc.config.build` to get a :class:`~platoonmpc.errors.ConfigError`
    naming the entry, e.g. ``GraphConfig.weights.2.3: must be ≥ 0 (got -0.1)``. The
    number of cars is not part of this object; :func:`make_graph` checks that a custom
    matrix matches it.
    """

    topology: Topology = Field("plf", description="V2V topology, one of TOPOLOGIES")
    weights: list[list[float]] | None = Field(
        None, description="custom only: n×n weights n_ij (rows of followers sum to 1) "
                          "or 0/1 adjacency a_ij (rows then normalised); row 0 all zero")
    leader_weight: Annotated[float, Field(gt=0, lt=1)] | None = Field(
        None, description="plf only: leader share n_i0 of cars i ≥ 2, in (0, 1); "
                          f"None means {DEFAULT_LEADER_WEIGHT}")

    @field_validator("weights")
    @classmethod
    def _check_weights(cls, value: list[list[float]] | None,
                       info: ValidationInfo) -> list[list[float]] | None:
        topology = info.data.get("topology")
        if topology is None:  # the topology itself failed and is reported on its own
            return value
        if topology == "custom" and value is None:
            raise PydanticCustomError(
                "graph_weights", "topology 'custom' needs the n×n matrix of weights n_ij "
                                 "(or a 0/1 adjacency a_ij)")
        if topology != "custom" and value is not None:
            raise PydanticCustomError(
                "graph_weights", f"only with topology 'custom' (topology {topology!r} "
                                 "fixes its own weights)")
        if value is not None:
            problems = _matrix_problems(value, allow_adjacency=True)
            if problems:
                # Raised as a ValidationError so that each problem carries its own
                # location (weights.i.j), like pydantic's own per-entry errors.
                raise ValidationError.from_exception_data(cls.__name__, [
                    InitErrorDetails(type=PydanticCustomError("graph_weights", msg),
                                     loc=loc, input=got) for loc, msg, got in problems])
        return value

    @field_validator("leader_weight")
    @classmethod
    def _check_leader_weight(cls, value: float | None, info: ValidationInfo) -> float | None:
        topology = info.data.get("topology")
        if value is not None and topology is not None and topology != "plf":
            raise PydanticCustomError(
                "graph_leader_weight", f"only with topology 'plf' (got topology {topology!r})")
        return value

    @property
    def leader_share(self) -> float:
        """Leader weight ``n_i0`` that ``plf`` uses for cars ``i ≥ 2`` (dimensionless)."""
        return DEFAULT_LEADER_WEIGHT if self.leader_weight is None else self.leader_weight


def _matrix_problems(rows: Any, *,
                     allow_adjacency: bool) -> list[tuple[tuple[int, ...], str, Any]]:
    """Every violation of eq. (2)'s conditions in ``rows``: ``(location, message, value)``.

    ``allow_adjacency`` accepts an all-0/1 matrix whatever its row sums (see the module
    docstring). Entry checks come first; row sums are only checked on finite entries.
    """
    n = len(rows)
    if n == 0:
        return [((), "needs at least one row (the leader)", rows)]
    bad_rows = [((i,), f"row {i} has {len(row)} entries; the matrix must be "
                       f"square ({n}×{n})", row)
                for i, row in enumerate(rows) if len(row) != n]
    if bad_rows:
        return bad_rows
    W = np.asarray(rows, dtype=float)
    finite = np.isfinite(W)
    nonzero = finite & (W != 0)  # a NaN is reported once, as not finite
    problems: list[tuple[tuple[int, ...], str, Any]] = []
    for i, j in zip(*np.nonzero(~finite)):
        problems.append(((int(i), int(j)), "must be finite", float(W[i, j])))
    for i, j in zip(*np.nonzero(finite & (W < 0))):
        problems.append(((int(i), int(j)), "must be ≥ 0", float(W[i, j])))
    for i in np.flatnonzero(np.diag(nonzero)):
        if i > 0:  # row 0 is reported below, with the leader's reason
            problems.append(((int(i), int(i)), "must be 0 (n_ii = 0: a car does not "
                                               "listen to itself)", float(W[i, i])))
    for j in np.flatnonzero(nonzero[0]):
        problems.append(((0, int(j)), "must be 0: the leader (car 0) listens to no one, "
                                      "it follows an exogenous speed profile",
                         float(W[0, j])))
    if problems:
        return problems
    for i in range(1, n):
        if W[i, i - 1] <= 0:
            problems.append(((i, i - 1), f"must be > 0: car {i} must receive from its "
                                         f"predecessor (car {i - 1}); {_PREDECESSOR_WHY}",
                             float(W[i, i - 1])))
    adjacency = allow_adjacency and bool(np.all((W == 0) | (W == 1)))
    if not adjacency:
        sums = W[1:].sum(axis=1)
        for i in np.flatnonzero(np.abs(sums - 1.0) > ROW_SUM_TOL) + 1:
            hint = ("; a matrix of only 0s and 1s is read as an adjacency a_ij and "
                    "normalised" if allow_adjacency else "")
            problems.append(((int(i),), f"row {i} must sum to 1 (Σ_j n_ij = 1, eq. (2)), "
                                        f"sums to {sums[i - 1]:.12g}{hint}",
                             [float(x) for x in W[i]]))
    return problems


def _normalise_rows(W: np.ndarray) -> np.ndarray:
    """Divide each non-zero row by its sum (the leader's zero row stays zero)."""
    sums = W.sum(axis=1, keepdims=True)
    return np.divide(W, sums, out=np.zeros_like(W), where=sums > 0)


def _topology_weights(cfg: GraphConfig, n: int) -> np.ndarray:
    """The n×n weights ``n_ij`` of one of the named topologies (see :class:`GraphConfig`)."""
    A = np.zeros((n, n))
    cars = np.arange(n)
    followers = cars[1:]
    if cfg.topology == "plf":
        A[cars[2:], cars[2:] - 1] = 1.0 - cfg.leader_share
        A[cars[2:], 0] = cfg.leader_share
        if n > 1:
            A[1, 0] = 1.0  # car 1's predecessor is the leader: one link, weight 1
        return A
    if cfg.topology == "a2a":
        A[1:] = 1.0
        A[cars, cars] = 0.0
        return _normalise_rows(A)
    A[followers, followers - 1] = 1.0  # pf, bd and tpf all listen to i − 1
    if cfg.topology == "bd":
        middle = cars[1:-1]
        A[middle, middle + 1] = 1.0
    elif cfg.topology == "tpf":
        A[cars[2:], cars[2:] - 2] = 1.0
    return _normalise_rows(A)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class PlatoonGraph:
    """The platoon's V2V graph G = (V, E, A) with the weights ``n_ij`` of eq. (2).

    Build one with :func:`make_graph`; a direct construction is validated the same way
    (``ValueError`` naming the entry). Both arrays are copied and read-only.

    Attributes
    ----------
    n : int
        Number of cars, ``0`` = leader (front) … ``n − 1`` (rear).
    A : numpy.ndarray, shape (n, n), int
        Adjacency: ``A[i, j] = 1`` when car ``i`` receives from car ``j``; ``A = W > 0``.
    W : numpy.ndarray, shape (n, n), float
        Weights ``n_ij`` of eq. (2) (dimensionless): row 0 is zero (the leader), every
        follower row sums to 1, ``n_ii = 0`` and ``n_i,i−1 > 0``.
    """

    n: int
    A: np.ndarray
    W: np.ndarray
    _senders: tuple[tuple[int, ...], ...] = field(init=False, repr=False)
    _receivers: tuple[tuple[int, ...], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = operator.index(self.n)
        if n < 1:
            raise ValueError(f"n: a platoon has at least one car (got {n})")
        W = np.array(self.W, dtype=float)
        A = np.array(self.A)
        for label, arr in (("A", A), ("W", W)):
            if arr.shape != (n, n):
                raise ValueError(f"{label}: must have shape ({n}, {n}) (got {arr.shape})")
        problems = _matrix_problems(W.tolist(), allow_adjacency=False)
        if problems:
            raise ValueError("; ".join(
                f"W{''.join(f'[{k}]' for k in loc)}: {msg} (got {got!r})"
                for loc, msg, got in problems))
        if not np.array_equal(A, W > 0):
            i, j = np.argwhere(A != (W > 0))[0]
            raise ValueError(f"A[{i}][{j}]: must be 1 exactly where W > 0 "
                             f"(got A = {A[i, j]!r}, W = {W[i, j]!r})")
        object.__setattr__(self, "n", n)
        object.__setattr__(self, "A", _read_only(A.astype(np.int64)))
        object.__setattr__(self, "W", _read_only(W))
        # Precomputed once: the car asks for its neighbours every step.
        object.__setattr__(self, "_senders", tuple(
            tuple(int(j) for j in np.flatnonzero(row)) for row in self.A))
        object.__setattr__(self, "_receivers", tuple(
            tuple(int(i) for i in np.flatnonzero(col)) for col in self.A.T))

    def _car(self, i: int) -> int:
        i = operator.index(i)
        if not 0 <= i < self.n:  # a negative index must not wrap to the rear car
            raise IndexError(f"car {i} is not in a platoon of {self.n} cars "
                             f"(0 … {self.n - 1})")
        return i

    def neighbours(self, i: int) -> tuple[int, ...]:
        """``N_i``: the cars whose messages car ``i`` uses in eq. (2), ascending."""
        return self._senders[self._car(i)]

    def senders_of(self, i: int) -> tuple[int, ...]:
        """The cars car ``i`` receives from (``A[i, j] = 1``); the same as ``N_i``."""
        return self._senders[self._car(i)]

    def receivers_of(self, j: int) -> tuple[int, ...]:
        """The cars that car ``j``'s message must reach (``A[i, j] = 1``), ascending."""
        return self._receivers[self._car(j)]

    def predecessor(self, i: int) -> int | None:
        """The car ahead of car ``i`` (``i − 1``), or ``None`` for the leader."""
        i = self._car(i)
        return i - 1 if i > 0 else None

    def reference(self, i: int, s_neighbours: Mapping[int, np.ndarray],
                  d0: float) -> np.ndarray | None:
        """Car ``i``'s progress reference, eq. (2): :func:`progress_reference` on ``W[i]``."""
        return progress_reference(self._car(i), self.W[i], s_neighbours, d0)


def make_graph(cfg: GraphConfig, n_cars: int) -> PlatoonGraph:
    """Build the V2V graph of ``n_cars`` cars from its configuration.

    Parameters
    ----------
    cfg : GraphConfig
        Topology (and, for ``custom``, the matrix ``weights``).
    n_cars : int
        Number of cars, ≥ 1; car 0 is the leader.

    Returns
    -------
    PlatoonGraph
        Adjacency ``A`` and weights ``W`` (``n_ij`` of eq. (2), rows of followers sum
        to 1; a custom 0/1 adjacency is normalised to equal weights per row).

    Raises
    ------
    ConfigError
        ``n_cars`` below 1, or a custom matrix that is not ``n_cars`` × ``n_cars``.
    """
    try:
        n = operator.index(n_cars)
    except TypeError:
        raise ConfigError(f"n_cars: must be an integer (got {n_cars!r})") from None
    if n < 1:
        raise ConfigError(f"n_cars: a platoon has at least one car (got {n})")
    if cfg.topology == "custom":
        k = len(cfg.weights or [])
        if k != n:
            raise ConfigError(f"GraphConfig.weights: a {k}×{k} matrix for {n} cars; it "
                              "must be n×n with n the number of cars")
        W = _normalise_rows(np.asarray(cfg.weights, dtype=float))
    else:
        W = _topology_weights(cfg, n)
    return PlatoonGraph(n=n, A=(W > 0).astype(np.int64), W=W)


def progress_reference(i: int, weights: np.ndarray, s_neighbours: Mapping[int, np.ndarray],
                       d0: float) -> np.ndarray | None:
    """Cooperative progress reference of car ``i`` over the horizon, eq. (2).

    ``s_i^ref = Σ_j n_ij (s_j + (j − i) d0) / Σ_j n_ij`` over the neighbours ``j`` present
    in ``s_neighbours`` with ``n_ij > 0``. With every neighbour present the denominator
    is 1 and this is eq. (2) exactly; when a message never arrived (its key is absent)
    the weights are renormalised over the neighbours present, a graceful degradation
    beyond the paper. Keys with zero weight (cars outside ``N_i``, car ``i`` itself) are
    ignored.

    Parameters
    ----------
    i : int
        The car's index (0 = leader, at the front); a car ahead has ``j < i``, so
        ``(j − i) d0`` is negative.
    weights : numpy.ndarray, shape (n,)
        Row ``i`` of the weight matrix, ``n_ij`` (dimensionless), e.g. ``graph.W[i]``.
    s_neighbours : Mapping[int, numpy.ndarray]
        Neighbour ``j`` → its (reconstructed) progress ``s_j`` [m]: 1-D arrays of one
        length, typically the ``N + 1`` horizon nodes (or all scalars).
    d0 : float
        Spacing offset ``d0`` between consecutive cars [m].

    Returns
    -------
    numpy.ndarray or None
        ``s_i^ref`` [m], a new array shaped like one ``s_j``; ``None`` when no
        neighbour with a positive weight is present (always for the leader, whose row
        is zero).

    Raises
    ------
    ValueError
        A key outside ``0 … n − 1`` or trajectories of different shapes.
    """
    return NeighbourWeights(i, weights).reference(s_neighbours, d0)


class NeighbourWeights:
    """Row ``i`` of the weight matrix, ready for eq. (2) every step
    (:func:`progress_reference`'s work that depends on the weights and on which
    neighbours are present only, done once per set of neighbours present and kept).

    Parameters
    ----------
    i : int
        The car's index.
    weights : numpy.ndarray, shape (n,)
        Row ``i`` of the weight matrix, ``n_ij`` (copied).
    """

    _KEPT = 64  # sets of neighbours present kept (a car sees few: all, some lost)

    def __init__(self, i: int, weights: np.ndarray):
        self.i = i
        self.weights = _read_only(np.array(weights, dtype=float))
        self._terms: dict[tuple, tuple | None] = {}

    def reference(self, s_neighbours: Mapping[int, np.ndarray], d0: float
                  ) -> np.ndarray | None:
        """:func:`progress_reference` of car ``i`` on these weights."""
        if not s_neighbours:
            return None
        present = tuple(s_neighbours)
        terms = self._terms.get(present)
        if terms is None and present not in self._terms:
            terms = self._prepare(present)
            if len(self._terms) >= self._KEPT:
                self._terms.clear()
            self._terms[present] = terms
        if terms is None:
            return None
        keys, w, lag = terms
        try:
            S = np.array([s_neighbours[j] for j in keys], dtype=float)
        except ValueError:
            S = None
        if S is None or S.ndim > 2:
            shapes = {int(j): np.shape(s_neighbours[j]) for j in keys}
            raise ValueError(f"s_neighbours: every trajectory must be one 1-D array of the "
                             f"same length (got shapes {shapes})") from None
        return w @ S + d0 * lag

    def _prepare(self, present: tuple):
        """``(keys, w, Σ_j w_j (j − i))`` of the neighbours present with a positive
        weight, ``w`` renormalised over them; None when there is none."""
        w_row = self.weights
        keys = [operator.index(j) for j in present]
        if min(keys) < 0 or max(keys) >= w_row.size:  # a negative key would wrap silently
            raise ValueError(f"s_neighbours: car indices must lie in 0 … {w_row.size - 1} "
                             f"(got {sorted(keys)})")
        keys = [j for j in keys if w_row[j] > 0]
        if not keys:
            return None
        js = np.array(keys, dtype=np.intp)
        # Σ n_ij s_j + d0 Σ n_ij (j − i) over all nodes at once, the weights renormalised
        # first (a denormal weight times s would lose its digits before the division)
        w = w_row[js]
        w = _read_only(w / w.sum())
        return tuple(keys), w, float(w @ (js - self.i))
