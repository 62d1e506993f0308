"""The communication graph of Section II-B: (6), Lemma 2, Assumptions 1-2 (agents/graph.py)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.graph import Graph, GraphError, connected_topology

PAPER_EDGES = [[0, 1], [1, 2], [2, 1], [1, 3], [3, 1], [2, 3], [3, 2]]  # Fig. 2 is not in the paper's text (docs/design/departures.md)


@pytest.fixture
def paper() -> Graph:
    return Graph.from_edges(3, PAPER_EDGES)


def test_paper_adjacency_has_a_ij_one_for_edge_j_to_i(paper):
    a = np.array([[0, 0, 0, 0],
                  [1, 0, 1, 1],   # follower 1 hears 0, 2, 3
                  [0, 1, 0, 1],   # follower 2 hears 1, 3
                  [0, 1, 1, 0]],  # follower 3 hears 1, 2
                 dtype=float)
    np.testing.assert_array_equal(paper.adjacency, a)


def test_paper_laplacian_eq6_exact(paper):
    np.testing.assert_array_equal(paper.laplacian, [[0, 0, 0, 0],
                                                    [-1, 3, -1, -1],
                                                    [0, -1, 2, -1],
                                                    [0, -1, -1, 2]])
    np.testing.assert_array_equal(paper.laplacian.sum(axis=1), 0.0)


def test_paper_h_a0_and_h_prime(paper):
    np.testing.assert_array_equal(paper.h, [[3, -1, -1], [-1, 2, -1], [-1, -1, 2]])
    np.testing.assert_array_equal(paper.a0, np.diag([1.0, 0.0, 0.0]))
    np.testing.assert_array_equal(paper.h_prime, [[4, -1, -1], [-1, 2, -1], [-1, -1, 2]])
    # The partition (6): the first column below the corner is -A0 1_N, the first row is zero
    # (no edge from a follower to the leader).
    np.testing.assert_array_equal(paper.laplacian[1:, 0], -paper.a0 @ np.ones(3))
    np.testing.assert_array_equal(paper.laplacian[0, :], 0.0)


def test_paper_h_is_nonsingular_with_positive_real_eigenvalues_lemma2(paper):
    assert np.linalg.det(paper.h) == pytest.approx(3.0)  # 3(4-1) - 3 - 3
    assert np.all(np.linalg.eigvals(paper.h).real > 0.0)
    assert np.all(np.linalg.eigvals(paper.h_prime).real > 0.0)


def test_paper_neighbour_sets(paper):
    assert paper.neighbours(1) == {0: 1.0, 2: 1.0, 3: 1.0}
    assert paper.neighbours(2) == {1: 1.0, 3: 1.0}
    assert paper.neighbours(3) == {1: 1.0, 2: 1.0}


def test_edge_order_does_not_matter():
    assert Graph.from_edges(3, PAPER_EDGES[::-1]) == Graph.from_edges(3, PAPER_EDGES)


@pytest.mark.parametrize("edges,needles", [
    (PAPER_EDGES + [[1, 0]], ["(1, 0)", "leader"]),                           # into the leader
    ([[0, 1], [1, 2], [1, 3], [3, 1]], ["(1, 2)", "mutual"]),                # 1 -> 2 without 2 -> 1
    ([[0, 1], [2, 3], [3, 2]], ["[2, 3]", "spanning tree"]),                  # 2, 3 unreachable
    ([[0, 1], [1, 2], [2, 1]], ["[3]", "reached"]),                           # 3 isolated
    (PAPER_EDGES + [[2, 2]], ["(2, 2)", "self-loop"]),
    (PAPER_EDGES + [[1, 2]], ["(1, 2)", "twice"]),
    (PAPER_EDGES + [[0, 4]], ["(0, 4)", "outside"]),
    (PAPER_EDGES + [[-1, 2]], ["(-1, 2)", "outside"]),
    (PAPER_EDGES + [[0, 1, 2]], ["[0, 1, 2]", "pair"]),
])
def test_invalid_graph_error_names_the_node_or_edge(edges, needles):
    with pytest.raises(GraphError) as info:
        Graph.from_edges(3, edges)
    for needle in needles:
        assert needle in str(info.value)


def test_graph_error_is_a_value_error_and_needs_a_follower():
    assert issubclass(GraphError, ValueError)
    with pytest.raises(GraphError, match="at least one follower"):
        Graph.from_edges(0, [])


def test_no_edge_from_the_leader_fails_spanning_tree():
    with pytest.raises(GraphError, match=r"\[1, 2\]"):
        Graph.from_edges(2, [[1, 2], [2, 1]])


def _check_assumptions(g: Graph, n: int) -> None:
    edges = set(g.edges)
    assert g.n_followers == n
    assert all(i != 0 for (_, i) in edges)                              # nothing into the leader
    assert all((i, j) in edges for (j, i) in edges if j != 0)           # mutual follower links
    assert all(j != i for (j, i) in edges)
    h = g.h
    assert abs(np.linalg.det(h)) > 1e-9                                 # Lemma 2 / Assumption 2
    assert np.all(np.linalg.eigvals(h).real > 1e-12)
    # Spanning tree rooted at 0, by repeated squaring of (I + A^T) on reachability.
    a = g.adjacency
    reach = np.eye(n + 1, dtype=bool)
    for _ in range(n + 1):
        reach = reach | ((reach.astype(int) @ (a.T > 0).astype(int)) > 0)
    assert reach[0].all()


@given(st.integers(0, 2**32 - 1), st.integers(1, 12), st.one_of(st.none(), st.integers(0, 10)))
def test_connected_topology_always_satisfies_assumptions(seed, n, extra):
    g = connected_topology(n, np.random.default_rng(seed), extra)
    _check_assumptions(g, n)
    # Rebuilding from its own edges passes the checks again and gives the same graph.
    assert Graph.from_edges(n, [list(e) for e in g.edges]) == g


def test_connected_topology_is_reproducible_from_the_generator():
    a = connected_topology(8, np.random.default_rng(42))
    b = connected_topology(8, np.random.default_rng(42))
    assert a == b
