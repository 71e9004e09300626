"""V2V graph and the cooperative progress reference, eq. (2), against hand computations."""

from typing import get_args

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from platoonmpc.config import build
from platoonmpc.errors import ConfigError
from platoonmpc.platoon.graph import (
    ROW_SUM_TOL,
    TOPOLOGIES,
    GraphConfig,
    NeighbourWeights,
    PlatoonGraph,
    Topology,
    make_graph,
    progress_reference,
)

D0 = 10.0
# Four cars over a horizon of three nodes [m]; car 0 leads. Chosen off-formation so that
# every weight shows in the result.
S = {
    0: np.array([100.0, 101.0, 102.0]),
    1: np.array([89.0, 90.0, 92.0]),
    2: np.array([80.0, 81.0, 81.0]),
    3: np.array([69.0, 71.0, 72.0]),
}
THIRD = 1.0 / 3.0


def graph(topology, n=4, **kw):
    return make_graph(build(GraphConfig, {"topology": topology, **kw}), n)


def others(i):
    return {j: s for j, s in S.items() if j != i}


# -- weights of the named topologies (4 cars), written out by hand -------------------

EXPECTED_W = {
    "pf": [[0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]],
    "plf": [[0, 0, 0, 0], [1, 0, 0, 0], [0.5, 0.5, 0, 0], [0.5, 0, 0.5, 0]],
    "bd": [[0, 0, 0, 0], [0.5, 0, 0.5, 0], [0, 0.5, 0, 0.5], [0, 0, 1, 0]],
    "tpf": [[0, 0, 0, 0], [1, 0, 0, 0], [0.5, 0.5, 0, 0], [0, 0.5, 0.5, 0]],
    "a2a": [[0, 0, 0, 0], [THIRD, 0, THIRD, THIRD], [THIRD, THIRD, 0, THIRD],
            [THIRD, THIRD, THIRD, 0]],
}


@pytest.mark.parametrize("topology", sorted(EXPECTED_W))
def test_named_topology_weights(topology):
    g = graph(topology)
    np.testing.assert_allclose(g.W, EXPECTED_W[topology], rtol=0, atol=1e-15)


def test_plf_leader_weight():
    g = graph("plf", leader_weight=0.25)
    np.testing.assert_allclose(
        g.W, [[0, 0, 0, 0], [1, 0, 0, 0], [0.25, 0.75, 0, 0], [0.25, 0, 0.75, 0]])


def test_topology_names_and_default():
    assert get_args(Topology) == TOPOLOGIES
    assert GraphConfig().topology == "plf"  # the paper's operational regime
    assert GraphConfig().leader_share == 0.5


# -- eq. (2) by hand: s_i^ref = Σ_j n_ij (s_j + (j − i) d0), d0 = 10 m ------------------

EXPECTED_REF = {
    # car 1 / 2 / 3
    "pf": {1: [90, 91, 92],            # s0 − 10
           2: [79, 80, 82],            # s1 − 10
           3: [70, 71, 71]},           # s2 − 10
    "plf": {1: [90, 91, 92],           # s0 − 10
            2: [79.5, 80.5, 82],       # ½(s0 − 20) + ½(s1 − 10) = ½[80 81 82] + ½[79 80 82]
            3: [70, 71, 71.5]},        # ½(s0 − 30) + ½(s2 − 10) = ½[70 71 72] + ½[70 71 71]
    "bd": {1: [90, 91, 91.5],          # ½(s0 − 10) + ½(s2 + 10) = ½[90 91 92] + ½[90 91 91]
           2: [79, 80.5, 82],          # ½(s1 − 10) + ½(s3 + 10) = ½[79 80 82] + ½[79 81 82]
           3: [70, 71, 71]},           # s2 − 10
    "tpf": {1: [90, 91, 92],           # s0 − 10
            2: [79.5, 80.5, 82],       # ½(s1 − 10) + ½(s0 − 20)
            3: [69.5, 70.5, 71.5]},    # ½(s2 − 10) + ½(s1 − 20) = ½[70 71 71] + ½[69 70 72]
    "a2a": {1: [269 / 3, 91, 275 / 3],        # ([90 91 92] + [90 91 91] + [89 91 92]) / 3
            2: [238 / 3, 242 / 3, 82],        # ([80 81 82] + [79 80 82] + [79 81 82]) / 3
            3: [209 / 3, 212 / 3, 215 / 3]},  # ([70 71 72] + [69 70 72] + [70 71 71]) / 3
}


@pytest.mark.parametrize("topology", sorted(EXPECTED_REF))
@pytest.mark.parametrize("i", [1, 2, 3])
def test_reference_by_hand(topology, i):
    g = graph(topology)
    ref = progress_reference(i, g.W[i], others(i), D0)
    np.testing.assert_allclose(ref, EXPECTED_REF[topology][i], rtol=0, atol=1e-12)
    np.testing.assert_allclose(g.reference(i, others(i), D0), ref, rtol=0, atol=0)


def test_plf_reference_with_leader_weight():
    g = graph("plf", leader_weight=0.25)
    # ¼(s0 − 30) + ¾(s2 − 10) = ¼[70 71 72] + ¾[70 71 71]
    np.testing.assert_allclose(progress_reference(3, g.W[3], S, D0), [70, 71, 71.25])


def test_custom_weights_reference():
    g = graph("custom", weights=[[0, 0, 0, 0], [1, 0, 0, 0], [0.2, 0.8, 0, 0],
                                 [0.1, 0.3, 0.6, 0]])
    # 0.1(s0 − 30) + 0.3(s1 − 20) + 0.6(s2 − 10)
    # = 0.1[70 71 72] + 0.3[69 70 72] + 0.6[70 71 71] = [69.7 70.7 71.4]
    np.testing.assert_allclose(progress_reference(3, g.W[3], S, D0), [69.7, 70.7, 71.4],
                               rtol=0, atol=1e-12)
    # 0.2(s0 − 20) + 0.8(s1 − 10) = 0.2[80 81 82] + 0.8[79 80 82]
    np.testing.assert_allclose(progress_reference(2, g.W[2], S, D0), [79.2, 80.2, 82],
                               rtol=0, atol=1e-12)


def test_custom_adjacency_is_normalised():
    g = graph("custom", weights=[[0, 0, 0, 0], [1, 0, 0, 0], [1, 1, 0, 0], [1, 1, 1, 0]])
    np.testing.assert_allclose(
        g.W, [[0, 0, 0, 0], [1, 0, 0, 0], [0.5, 0.5, 0, 0], [THIRD, THIRD, THIRD, 0]])
    np.testing.assert_array_equal(
        g.A, [[0, 0, 0, 0], [1, 0, 0, 0], [1, 1, 0, 0], [1, 1, 1, 0]])


def test_custom_rows_within_tolerance_are_renormalised():
    w = [[0, 0, 0], [1, 0, 0], [0.5, 0.5 + 0.5 * ROW_SUM_TOL, 0]]
    g = graph("custom", n=3, weights=w)
    assert g.W[2].sum() == pytest.approx(1.0, abs=1e-15)


# -- renormalisation over the neighbours present ---------------------------------------

def test_missing_leader_message_renormalises_plf():
    g = graph("plf")
    # Only the predecessor is heard: 1·(s2 − 10).
    ref = progress_reference(3, g.W[3], {2: S[2]}, D0)
    np.testing.assert_allclose(ref, [70, 71, 71], rtol=0, atol=1e-12)


def test_missing_neighbour_renormalises_a2a():
    g = graph("a2a")
    # Car 3's message lost: (½)(s0 − 10) + (½)(s2 + 10) = ½[90 91 92] + ½[90 91 91].
    ref = progress_reference(1, g.W[1], {0: S[0], 2: S[2]}, D0)
    np.testing.assert_allclose(ref, [90, 91, 91.5], rtol=0, atol=1e-12)


def test_no_neighbour_present_gives_none():
    g = graph("pf")
    assert progress_reference(3, g.W[3], {}, D0) is None
    # Cars 0 and 1 are heard but are not in N_3 = {2}: zero weight, ignored.
    assert progress_reference(3, g.W[3], {0: S[0], 1: S[1]}, D0) is None
    assert progress_reference(3, g.W[3], {0: S[0], 2: S[2]}, D0) == pytest.approx(S[2] - 10)


def test_leader_has_no_reference():
    for topology in sorted(EXPECTED_W):
        g = graph(topology)
        assert g.neighbours(0) == ()
        assert progress_reference(0, g.W[0], others(0), D0) is None


def test_reference_rejects_bad_input():
    g = graph("pf")
    with pytest.raises(ValueError, match="s_neighbours: car indices"):
        progress_reference(3, g.W[3], {-1: S[0], 2: S[2]}, D0)
    with pytest.raises(ValueError, match="s_neighbours: car indices"):
        progress_reference(3, g.W[3], {4: S[0]}, D0)
    g = graph("tpf")
    with pytest.raises(ValueError, match="1-D array of the same length"):
        progress_reference(3, g.W[3], {1: S[1], 2: S[2][:2]}, D0)


def test_kept_weights_are_progress_reference_on_every_set_present():
    """A car's NeighbourWeights keeps the weights of each set of neighbours present: the
    same numbers as progress_reference afresh, in any order of sets, and the same
    errors every time (a set that failed is not kept)."""
    g = graph("a2a")
    kept = NeighbourWeights(1, g.W[1])
    sets = [{0: S[0], 2: S[2], 3: S[3]}, {0: S[0], 2: S[2]}, {2: S[2]}, {}, {3: S[3]},
            {0: S[0], 2: S[2], 3: S[3]}, {2: S[2]}, {1: S[1]}]
    for _ in range(2):
        for heard in sets:
            got, want = kept.reference(heard, D0), progress_reference(1, g.W[1], heard, D0)
            if want is None:
                assert got is None
            else:
                np.testing.assert_array_equal(got, want)
    for _ in range(2):
        with pytest.raises(ValueError, match="s_neighbours: car indices"):
            kept.reference({-1: S[0], 2: S[2]}, D0)
        with pytest.raises(ValueError, match="1-D array of the same length"):
            kept.reference({0: S[0], 2: S[2][:2]}, D0)
    assert kept.weights is not g.W[1] and not kept.weights.flags.writeable



# -- the graph object --------------------------------------------------------------------

@pytest.mark.parametrize("topology", TOPOLOGIES[:-1])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 7])
def test_adjacency_matches_weights(topology, n):
    g = graph(topology, n=n)
    assert g.n == n and g.A.shape == g.W.shape == (n, n)
    np.testing.assert_array_equal(g.A, (g.W > 0).astype(int))
    assert set(np.unique(g.A)) <= {0, 1}
    np.testing.assert_array_equal(np.diag(g.W), 0)
    np.testing.assert_array_equal(g.W[0], 0)
    np.testing.assert_allclose(g.W[1:].sum(axis=1), 1, rtol=0, atol=1e-12)
    for i in range(n):
        assert g.neighbours(i) == g.senders_of(i) == tuple(np.flatnonzero(g.A[i]))
        assert g.receivers_of(i) == tuple(np.flatnonzero(g.A[:, i]))
        assert g.predecessor(i) == (None if i == 0 else i - 1)
        if i > 0:
            assert i - 1 in g.neighbours(i)  # the rear-end constraint needs it


def test_neighbour_sets_by_hand():
    g = graph("bd")
    assert [g.neighbours(i) for i in range(4)] == [(), (0, 2), (1, 3), (2,)]
    assert [g.receivers_of(j) for j in range(4)] == [(1,), (2,), (1, 3), (2,)]
    g = graph("plf")
    assert [g.neighbours(i) for i in range(4)] == [(), (0,), (0, 1), (0, 2)]
    assert g.receivers_of(0) == (1, 2, 3) and g.receivers_of(3) == ()


def test_arrays_are_read_only_and_indices_checked():
    g = graph("plf")
    with pytest.raises(ValueError):
        g.W[2, 0] = 0.9
    with pytest.raises(ValueError):
        g.A[0, 1] = 1
    for bad in (-1, 4):
        with pytest.raises(IndexError, match="not in a platoon of 4 cars"):
            g.neighbours(bad)
    with pytest.raises(IndexError):
        g.predecessor(-1)


def test_direct_construction_is_validated():
    W = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0.5, 0]])
    PlatoonGraph(3, (W > 0).astype(int), W)
    with pytest.raises(ValueError, match=r"A\[2\]\[1\]"):
        PlatoonGraph(3, np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0]]), W)
    with pytest.raises(ValueError, match=r"W\[2\]: row 2 must sum to 1"):
        PlatoonGraph(3, (W > 0).astype(int), W * [[1], [1], [2]])
    with pytest.raises(ValueError, match=r"A: must have shape \(4, 4\)"):
        PlatoonGraph(4, (W > 0).astype(int), W)


def test_single_car_platoon():
    for topology in TOPOLOGIES[:-1]:
        g = graph(topology, n=1)
        assert g.W.tolist() == [[0.0]] and g.neighbours(0) == () and g.predecessor(0) is None
    assert graph("custom", n=1, weights=[[0]]).n == 1


def test_config_round_trip():
    cfg = build(GraphConfig, {"topology": "custom", "weights": EXPECTED_W["tpf"]})
    assert build(GraphConfig, cfg.model_dump()) == cfg
    assert cfg.replace(topology="pf", weights=None).topology == "pf"


# -- validation: every message names the field -------------------------------------------

CUSTOM_OK = [[0, 0, 0, 0], [1, 0, 0, 0], [0.5, 0.5, 0, 0], [0, 0.5, 0.5, 0]]


def with_entry(i, j, value):
    w = [row[:] for row in CUSTOM_OK]
    w[i][j] = value
    return w


@pytest.mark.parametrize("data, pattern", [
    ({"topology": "custom", "weights": with_entry(2, 3, -0.1)},
     r"GraphConfig\.weights\.2\.3: must be ≥ 0 \(got -0\.1\)"),
    ({"topology": "custom", "weights": with_entry(2, 1, float("inf"))},
     r"GraphConfig\.weights\.2\.1: must be finite \(got inf\)"),
    ({"topology": "custom", "weights": with_entry(2, 2, 0.2)},
     r"GraphConfig\.weights\.2\.2: must be 0 \(n_ii = 0"),
    ({"topology": "custom", "weights": with_entry(0, 1, 1.0)},
     r"GraphConfig\.weights\.0\.1: must be 0: the leader"),
    ({"topology": "custom", "weights": with_entry(3, 0, 0.2)},
     r"GraphConfig\.weights\.3: row 3 must sum to 1 .*sums to 1\.2"),
    ({"topology": "custom",
      "weights": [[0, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0], [0, 0.5, 0.5, 0]]},
     r"GraphConfig\.weights\.2\.1: must be > 0: car 2 must receive from its predecessor "
     r"\(car 1\); the rear-end constraint \(paper, Section III-B\.3\)"),
    ({"topology": "custom", "weights": [[0, 0, 0], [1, 0], [0, 1, 0]]},
     r"GraphConfig\.weights\.1: row 1 has 2 entries; the matrix must be square"),
    ({"topology": "custom", "weights": []}, r"GraphConfig\.weights: needs at least one row"),
    ({"topology": "custom"}, r"GraphConfig\.weights: topology 'custom' needs"),
    ({"topology": "pf", "weights": CUSTOM_OK},
     r"GraphConfig\.weights: only with topology 'custom'"),
    ({"topology": "bd", "leader_weight": 0.3},
     r"GraphConfig\.leader_weight: only with topology 'plf'"),
    ({"topology": "plf", "leader_weight": 1.0}, r"GraphConfig\.leader_weight"),
    ({"topology": "plf", "leader_weight": 0.0}, r"GraphConfig\.leader_weight"),
    ({"topology": "ring"}, r"GraphConfig\.topology"),
    ({"topology": "plf", "extra": 1}, r"GraphConfig\.extra"),
])
def test_invalid_config_names_field(data, pattern):
    with pytest.raises(ConfigError, match=pattern):
        build(GraphConfig, data)


def test_mixed_adjacency_and_weights_is_not_repaired():
    # One 0/1 row among fractional ones is a typo, not an adjacency: rejected.
    w = [[0, 0, 0, 0], [1, 0, 0, 0], [1, 1, 0, 0], [0, 0.5, 0.5, 0]]
    with pytest.raises(ConfigError, match=r"weights\.2: row 2 must sum to 1.*sums to 2"):
        build(GraphConfig, {"topology": "custom", "weights": w})


def test_every_problem_is_reported():
    w = with_entry(2, 3, -0.1)
    w[1][1] = 0.5
    with pytest.raises(ConfigError) as err:
        build(GraphConfig, {"topology": "custom", "weights": w})
    assert "weights.2.3" in str(err.value) and "weights.1.1" in str(err.value)


def test_make_graph_checks_the_number_of_cars():
    cfg = build(GraphConfig, {"topology": "custom", "weights": CUSTOM_OK})
    with pytest.raises(ConfigError, match=r"GraphConfig\.weights: a 4×4 matrix for 3 cars"):
        make_graph(cfg, 3)
    for bad in (0, -2):
        with pytest.raises(ConfigError, match=r"n_cars: a platoon has at least one car"):
            make_graph(GraphConfig(), bad)
    with pytest.raises(ConfigError, match=r"n_cars: must be an integer"):
        make_graph(GraphConfig(), 2.5)


# -- property: the formation is a fixed point of eq. (2) ---------------------------------

@st.composite
def platoon_graphs(draw):
    n = draw(st.integers(1, 9))
    topology = draw(st.sampled_from(TOPOLOGIES))
    if topology != "custom":
        kw = {}
        if topology == "plf" and draw(st.booleans()):
            kw["leader_weight"] = draw(st.floats(0.01, 0.99))
        return graph(topology, n=n, **kw)
    # A random admissible matrix: predecessor link positive, others ≥ 0, rows sum to 1.
    raw = np.array(draw(hnp.arrays(float, (n, n), elements=st.floats(0, 5))))
    raw = np.tril(raw, -1) + np.triu(raw, 1)
    raw[0] = 0.0
    raw[np.arange(1, n), np.arange(n - 1)] += 0.1
    weights = (raw / np.maximum(raw.sum(axis=1, keepdims=True), 1e-300)).tolist()
    return graph("custom", n=n, weights=weights)


@settings(max_examples=300, deadline=None)
@given(g=platoon_graphs(),
       base=hnp.arrays(float, st.integers(1, 12), elements=st.floats(-1e4, 1e4)),
       d0=st.floats(0, 50), c=st.floats(-100, 100), data=st.data())
def test_formation_is_a_fixed_point(g, base, d0, c, data):
    s = {j: base - j * d0 + c for j in range(g.n)}
    for i in range(1, g.n):
        target = base - i * d0 + c
        ref = progress_reference(i, g.W[i], s, d0)
        np.testing.assert_allclose(ref, target, rtol=0, atol=1e-12 * (1 + np.abs(target).max()))
        # Lost messages: any non-empty subset of N_i keeps the formation a fixed point.
        heard = data.draw(st.sets(st.sampled_from(g.neighbours(i)), min_size=1))
        ref = progress_reference(i, g.W[i], {j: s[j] for j in heard}, d0)
        np.testing.assert_allclose(ref, target, rtol=0, atol=1e-12 * (1 + np.abs(target).max()))
