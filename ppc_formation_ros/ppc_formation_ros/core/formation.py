"""Frameworks, edges and rigidity (paper §2.1 and §3).

Conventions (see docs/conventions.md):
- agents are numbered 1..n as in the paper; arrays are indexed 0..n-1 (agent i is row i-1);
- an edge is an unordered pair stored as (i, j) with i < j, in the scenario's order;
- the edge vector is q~_ij = q_i - q_j, e_ij = ||q~_ij|| - d_ij, eta_ij = ||q~_ij||^2 - d_ij^2.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class RigidityReport:
    """The outcome of the rank tests of paper Definitions 2 and 3."""

    rank: int
    expected_rank: int
    n_edges: int
    #: smallest singular value that must be non-zero for infinitesimal rigidity
    margin: float
    #: largest singular value that must be zero (or 0.0 when there is none)
    largest_null_singular_value: float
    tolerance: float

    @property
    def infinitesimally_rigid(self) -> bool:
        return self.rank == self.expected_rank

    @property
    def minimally_rigid(self) -> bool:
        return self.n_edges == self.expected_rank

    @property
    def minimally_and_infinitesimally_rigid(self) -> bool:
        return self.infinitesimally_rigid and self.minimally_rigid


@dataclass(frozen=True, eq=False)
class Formation:
    """A desired framework (G*, q*): n agents in R^m, an edge list and a target realization."""

    q_star: np.ndarray  # (n, m)
    edges: tuple[tuple[int, int], ...]  # 1-based, i < j

    def __post_init__(self) -> None:
        q = np.array(self.q_star, dtype=float)
        q.setflags(write=False)
        object.__setattr__(self, "q_star", q)
        object.__setattr__(self, "edges", tuple((int(i), int(j)) for i, j in self.edges))

    @property
    def n(self) -> int:
        return self.q_star.shape[0]

    @property
    def m(self) -> int:
        return self.q_star.shape[1]

    @property
    def l(self) -> int:  # noqa: E743 - the paper's name for the edge count
        return len(self.edges)

    @cached_property
    def edge_index(self) -> tuple[np.ndarray, np.ndarray]:
        """0-based endpoint arrays (I, J) so that q~ = q[I] - q[J]."""
        e = np.asarray(self.edges, dtype=np.intp).reshape(-1, 2) - 1
        return e[:, 0].copy(), e[:, 1].copy()

    @cached_property
    def all_distances(self) -> np.ndarray:
        """(n, n) matrix of ||q*_i - q*_j|| over all pairs."""
        return pairwise_distances(self.q_star)

    @cached_property
    def d(self) -> np.ndarray:
        """(l,) desired edge lengths d_ij."""
        i, j = self.edge_index
        return self.all_distances[i, j]

    @cached_property
    def degrees(self) -> np.ndarray:
        """(n,) number of neighbours of each agent."""
        i, j = self.edge_index
        return np.bincount(np.concatenate([i, j]), minlength=self.n)

    def neighbors(self, agent: int) -> list[int]:
        """Neighbour ids of `agent` (1-based), in edge order."""
        out = []
        for i, j in self.edges:
            if i == agent:
                out.append(j)
            elif j == agent:
                out.append(i)
        return out

    def incidence(self) -> np.ndarray:
        return incidence_matrix(self.n, self.edges)


def pairwise_distances(q: np.ndarray) -> np.ndarray:
    diff = q[:, None, :] - q[None, :, :]
    return np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))


def incidence_matrix(n: int, edges) -> np.ndarray:
    """H (l x n): +1 at the edge's first endpoint i, -1 at j, so that H q = col(q_i - q_j).

    The paper's sign (+1 where the edge "sinks") is the opposite orientation; any orientation
    gives the same R^T eta, and this one makes the edge vector read as the paper's q~_ij.
    """
    h = np.zeros((len(edges), n))
    for k, (i, j) in enumerate(edges):
        h[k, i - 1] = 1.0
        h[k, j - 1] = -1.0
    return h


def edge_vectors(q: np.ndarray, edge_index: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(l, m) relative positions q~_ij = q_i - q_j."""
    i, j = edge_index
    return q[i] - q[j]


def rigidity_matrix(q: np.ndarray, edges) -> np.ndarray:
    """R(q) = P^T H_bar (l x mn), eq. (rigidmat): row k = [.. q~_ij^T (at i) .. -q~_ij^T (at j) ..]."""
    q = np.asarray(q, dtype=float)
    n, m = q.shape
    r = np.zeros((len(edges), n * m))
    for k, (i, j) in enumerate(edges):
        v = q[i - 1] - q[j - 1]
        r[k, (i - 1) * m:i * m] = v
        r[k, (j - 1) * m:j * m] = -v
    return r


def expected_rank(n: int, m: int) -> int:
    """mn - m(m+1)/2: the rank of an infinitesimally rigid framework (Definition 3)."""
    return m * n - m * (m + 1) // 2


def rigidity_report(q: np.ndarray, edges, tol: float | None = None) -> RigidityReport:
    """Rank test of R(q) by SVD, with the margin (the smallest singular value that must be non-zero).

    tol defaults to max(l, mn) * eps * sigma_max, numpy's matrix_rank rule.
    """
    q = np.asarray(q, dtype=float)
    n, m = q.shape
    r = rigidity_matrix(q, edges)
    s = np.linalg.svd(r, compute_uv=False) if r.size else np.zeros(0)
    if tol is None:
        tol = (max(r.shape) * np.finfo(float).eps * (s[0] if s.size else 0.0))
    rank = int(np.sum(s > tol))
    need = expected_rank(n, m)
    padded = np.concatenate([s, np.zeros(max(0, need + 1 - s.size))])
    margin = float(padded[need - 1]) if need > 0 else 0.0
    null_sv = float(padded[need]) if padded.size > need else 0.0
    return RigidityReport(rank=rank, expected_rank=need, n_edges=len(edges), margin=margin,
                          largest_null_singular_value=null_sv, tolerance=float(tol))


def shape_error(q: np.ndarray, formation: Formation) -> float:
    """max over ALL pairs of | ||q_i - q_j|| - ||q*_i - q*_j|| |: a flipped shape counts."""
    return float(np.max(np.abs(pairwise_distances(q) - formation.all_distances)))


def henneberg_formation(n: int, m: int, seed: int, spread: float = 3.0) -> Formation:
    """A random minimally and infinitesimally rigid framework built by Henneberg vertex additions.

    The first m+1 agents form a complete graph (a simplex); each later agent joins m earlier ones.
    Used for benchmarks and property tests; the target is a random point cloud.
    """
    if n < m + 1:
        raise ValueError(f"need at least {m + 1} agents in {m}D")
    rng = np.random.default_rng(seed)
    q = rng.uniform(-spread, spread, size=(n, m))
    edges = [(i, j) for i in range(1, m + 2) for j in range(i + 1, m + 2)]
    for v in range(m + 2, n + 1):
        dist = np.linalg.norm(q[: v - 1] - q[v - 1], axis=1)
        for u in np.argsort(dist)[:m]:
            edges.append((int(u) + 1, v))
    return Formation(q_star=q, edges=tuple(edges))
