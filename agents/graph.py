"""The communication graph of Section II-B: adjacency, Laplacian (6), H and H' = H + A0.

Node 0 is the leader, 1..N the followers. An edge (j, i) means i receives j's
information (j is a neighbour of i), so a_ij = 1.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class GraphError(ValueError):
    """The graph breaks Assumption 1 or 2; the message names the node or edge at fault."""


@dataclass(frozen=True)
class Graph:
    n_followers: int
    edges: tuple[tuple[int, int], ...]  # (from j, to i)

    @classmethod
    def from_edges(cls, n_followers: int, edges) -> "Graph":
        """Build and check Assumptions 1-2; raises GraphError naming what is wrong."""
        if n_followers < 1:
            raise GraphError(f"the graph needs at least one follower, got {n_followers}")
        seen: set[tuple[int, int]] = set()
        for e in edges:
            if len(e) != 2:
                raise GraphError(f"edge {list(e)} must be a pair [from, to]")
            j, i = int(e[0]), int(e[1])
            if not (0 <= j <= n_followers and 0 <= i <= n_followers):
                raise GraphError(f"edge ({j}, {i}) names a node outside 0..{n_followers}")
            if i == j:
                raise GraphError(f"edge ({j}, {i}) is a self-loop")
            if i == 0:
                raise GraphError(f"edge ({j}, 0) points into the leader: Assumption 1 forbids "
                                 "any path from a follower to the leader")
            if (j, i) in seen:
                raise GraphError(f"edge ({j}, {i}) is listed twice")
            seen.add((j, i))
        for j, i in sorted(seen):
            if j != 0 and (i, j) not in seen:
                raise GraphError(f"follower link ({j}, {i}) is not mutual: Assumption 1 needs "
                                 f"({i}, {j}) too")
        reached, frontier = {0}, [0]
        while frontier:
            j = frontier.pop()
            for (a, b) in seen:
                if a == j and b not in reached:
                    reached.add(b)
                    frontier.append(b)
        missing = [k for k in range(1, n_followers + 1) if k not in reached]
        if missing:
            raise GraphError(f"follower(s) {missing} cannot be reached from the leader: "
                             "Assumption 2 needs a spanning tree rooted at node 0")
        return cls(n_followers, tuple(sorted(seen)))

    @property
    def adjacency(self) -> np.ndarray:
        """A = [a_ij], a_ij = 1 for (j, i) in E, shape (N+1, N+1)."""
        a = np.zeros((self.n_followers + 1,) * 2)
        for j, i in self.edges:
            a[i, j] = 1.0
        return a

    @property
    def laplacian(self) -> np.ndarray:
        """L of (6): l_ii = sum_j a_ij, l_ij = -a_ij."""
        a = self.adjacency
        return np.diag(a.sum(axis=1)) - a

    @property
    def h(self) -> np.ndarray:
        """H, the follower block of L in (6)."""
        return self.laplacian[1:, 1:]

    @property
    def a0(self) -> np.ndarray:
        """A0 = diag(a_10, ..., a_N0) of (6)."""
        return np.diag(self.adjacency[1:, 0])

    @property
    def h_prime(self) -> np.ndarray:
        """H' = H + A0 of (26)."""
        return self.h + self.a0

    def jacobi_radius(self) -> float:
        """The largest eigenvalue of D^-1 A, with A the followers' adjacency and D the
        diagonal of H (each follower's total weight, the leader's included): how slowly one
        Jacobi sweep per step solves H r = s, the observer's rates (16) (agents/observer.py,
        the pipelined exchange)."""
        d = np.diag(self.h)
        a = self.adjacency[1:, 1:]
        scaled = a / np.sqrt(np.outer(d, d))  # similar to D^-1 A, and symmetric
        return float(np.linalg.eigvalsh(scaled).max())

    def neighbours(self, i: int) -> dict[int, float]:
        """N_i with weights: {j: a_ij}."""
        return {j: 1.0 for (j, k) in self.edges if k == i}


def connected_topology(n_followers: int, rng: np.random.Generator, extra_links: int | None = None) -> Graph:
    """A random graph meeting Assumptions 1-2: a random tree of mutual follower links fed by the
    leader at one follower, plus random extra mutual links (benchmarks and property tests)."""
    edges = [(0, 1)]
    for k in range(2, n_followers + 1):
        parent = int(rng.integers(1, k))
        edges += [(parent, k), (k, parent)]
    extra = n_followers // 2 if extra_links is None else extra_links
    for _ in range(extra):
        a, b = (int(v) for v in rng.choice(np.arange(1, n_followers + 1), size=2, replace=False)) \
            if n_followers >= 2 else (1, 1)
        if a != b and (a, b) not in edges:
            edges += [(a, b), (b, a)]
    return Graph.from_edges(n_followers, edges)
