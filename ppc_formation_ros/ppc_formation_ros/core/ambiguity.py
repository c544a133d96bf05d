"""Amb(F*): the realizations of a formation's edge lengths that are not congruent to q* (paper §2.1).

Two frameworks are congruent when one is the other moved by a rotation, a translation and
possibly a reflection (the paper's Iso includes reflections). Their distance is the Procrustes
distance with reflection: min over orthogonal O and t of ‖q − (p O + t)‖_F, over all agents.

**Search** (`find_realizations`): a multi-start Newton solve of ‖q_i − q_j‖² = d_ij² over the
edges, with the frame pinned (agent a at the origin, agent b on the first axis, in 3D agent c
in the first plane), so that a minimally rigid graph gives a square system. Each start is
solved by Levenberg–Marquardt (scipy.optimize.least_squares); a start counts when every edge
length is met to SOLVED_TOL·L. The solutions are deduplicated by the Procrustes distance
(SAME_TOL·L). Starts come in batches until the count has not grown over the last half of the
starts (the starts doubled without a new class), or until `max_starts` (then `saturated` is
False). The class of q* is Iso(F*); the others are Amb(F*), each stored as its congruent copy
nearest to q*, nearest first.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .formation import Formation, pairwise_distances, rigidity_report

#: a start is a realization when every |‖q_i − q_j‖ − d_ij| ≤ SOLVED_TOL · L
SOLVED_TOL = 1e-9
#: two realizations are one class when their Procrustes distance is ≤ SAME_TOL · L
SAME_TOL = 1e-6
BATCH = 64
MIN_STARTS = 512


def _centred(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q - q.mean(axis=-2, keepdims=True)


def procrustes_distances(q: np.ndarray, refs: np.ndarray) -> np.ndarray:
    """(K,) Procrustes distances with reflection from q (n, m) to each of refs (K, n, m)."""
    a, b = _centred(q), _centred(refs)
    if b.shape[0] == 0:
        return np.zeros(0)
    s = np.linalg.svd(np.einsum("kni,nj->kij", b, a), compute_uv=False)  # singular values of B_k^T A
    d2 = np.sum(a * a) + np.sum(b * b, axis=(1, 2)) - 2.0 * s.sum(axis=1)
    return np.sqrt(np.clip(d2, 0.0, None))


def procrustes_distance(q: np.ndarray, p: np.ndarray) -> float:
    """min over orthogonal O (reflections included) and t of ‖q − (p O + t)‖_F."""
    return float(procrustes_distances(q, np.asarray(p, dtype=float)[None])[0])


def aligned_to(p: np.ndarray, target: np.ndarray) -> np.ndarray:
    """p moved by a rotation, a translation and possibly a reflection onto target (least squares)."""
    from scipy.linalg import orthogonal_procrustes

    a, b = _centred(p), _centred(target)
    r, _ = orthogonal_procrustes(a, b)
    return a @ r + np.asarray(target, dtype=float).mean(axis=0)


@dataclass(frozen=True)
class Pinning:
    """Which coordinates of q are free: agent a fixed at 0, b on axis 0, (3D) c in the plane 0-1."""

    n: int
    m: int
    free: np.ndarray  # flat indices of q.ravel() that are unknowns

    @staticmethod
    def of(f: Formation) -> "Pinning":
        a, b = (k - 1 for k in f.edges[0])
        others = [k for k in range(f.n) if k not in (a, b)]
        c = next((k for k in others if {(min(a, k) + 1, max(a, k) + 1), (min(b, k) + 1, max(b, k) + 1)}
                  <= set(f.edges)), others[0])
        fixed = {a * f.m + x for x in range(f.m)} | {b * f.m + x for x in range(1, f.m)}
        if f.m == 3:
            fixed.add(c * f.m + 2)
        return Pinning(f.n, f.m, np.array([k for k in range(f.n * f.m) if k not in fixed]))

    def q(self, x: np.ndarray) -> np.ndarray:
        flat = np.zeros(self.n * self.m)
        flat[self.free] = x
        return flat.reshape(self.n, self.m)


def _solve(f: Formation, pin: Pinning, x0: np.ndarray, length: float) -> np.ndarray | None:
    """One Levenberg–Marquardt solve from x0: the realization q (n, m), or None if it failed."""
    i, j = f.edge_index
    d2 = f.d ** 2 / length ** 2
    rows = np.arange(f.l)

    def residual(x):
        q = pin.q(x)
        return np.sum((q[i] - q[j]) ** 2, axis=1) / length ** 2 - d2

    def jacobian(x):
        q = pin.q(x)
        g = 2.0 * (q[i] - q[j]) / length ** 2
        full = np.zeros((f.l, f.n, f.m))
        full[rows, i] = g
        full[rows, j] = -g
        return full.reshape(f.l, -1)[:, pin.free]

    sol = least_squares(residual, x0, jac=jacobian, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                        max_nfev=100 * len(x0))
    q = pin.q(sol.x)
    if not np.all(np.isfinite(q)):
        return None
    err = np.abs(np.linalg.norm(q[i] - q[j], axis=1) - f.d)
    return q if float(err.max()) <= SOLVED_TOL * length else None


@dataclass(frozen=True, eq=False)
class Realizations:
    """What the search found for one formation: Amb(F*) and how it was found."""

    realizations: np.ndarray  # (K, n, m): Amb(F*), each as its congruent copy nearest to q*, nearest first
    hits: tuple[int, ...]  # starts that reached each of them
    iso_hits: int  # starts that reached q*'s own class
    starts: int
    converged: int  # starts that reached a realization
    last_new_at: int  # the start (1-based) that found the last new class
    saturated: bool  # the count did not grow over the last half of the starts
    seed: int

    @property
    def count(self) -> int:
        return len(self.realizations)

    @property
    def unseen_share(self) -> float:
        """Good–Turing estimate of the chance that one more converged start finds a new class."""
        singles = sum(h == 1 for h in self.hits) + (self.iso_hits == 1)
        return singles / self.converged if self.converged else math.nan


def _random_start(rng, f: Formation, pin: Pinning) -> np.ndarray:
    """Gaussian positions around the origin with a spread drawn between 0.5 and 2 radii of q*."""
    radius = float(np.sqrt(np.mean(np.sum(_centred(f.q_star) ** 2, axis=1))))
    q = rng.normal(size=(f.n, f.m)) * radius * rng.uniform(0.5, 2.0)
    return q.ravel()[pin.free]


class _Classes:
    """The distinct realizations found so far, with the pairwise distances as a quick pre-filter."""

    def __init__(self, f: Formation, length: float):
        self.f, self.length = f, length
        self.reps: list[np.ndarray] = [np.array(f.q_star)]
        self.keys: list[np.ndarray] = [pairwise_distances(f.q_star)]
        self.hits: list[int] = [0]

    def add(self, q: np.ndarray) -> bool:
        """Count q in its class; True if it is a new one."""
        key = pairwise_distances(q)
        near = [k for k, other in enumerate(self.keys) if np.max(np.abs(other - key)) <= 1e3 * SAME_TOL * self.length]
        for k in near:
            if procrustes_distance(q, self.reps[k]) <= SAME_TOL * self.length:
                self.hits[k] += 1
                return False
        self.reps.append(aligned_to(q, self.f.q_star))
        self.keys.append(key)
        self.hits.append(1)
        return True


def find_realizations(f: Formation, seed: int, max_starts: int = 20_000, progress=None) -> Realizations:
    """Amb(F*) by multi-start Newton (see the module docstring); `progress(starts, classes)` per batch."""
    if f.l < f.m * f.n - f.m * (f.m + 1) // 2:
        raise ValueError(f"the graph has {f.l} edges: too few to be rigid in {f.m}D")
    rng = np.random.default_rng(seed)
    length = float(np.mean(f.d))
    pin = Pinning.of(f)
    classes = _Classes(f, length)
    starts = converged = last_new = 0
    while True:
        for _ in range(BATCH):
            starts += 1
            q = _solve(f, pin, _random_start(rng, f, pin), length)
            if q is not None:
                converged += 1
                if classes.add(q):
                    last_new = starts
        if progress:
            progress(starts, len(classes.reps))
        saturated = starts >= MIN_STARTS and last_new <= starts // 2
        if saturated or starts >= max_starts:
            break
    amb = sorted(range(1, len(classes.reps)), key=lambda k: procrustes_distance(classes.reps[k], f.q_star))
    reps = np.array([classes.reps[k] for k in amb]).reshape(len(amb), f.n, f.m)
    return Realizations(reps, tuple(classes.hits[k] for k in amb), classes.hits[0], starts, converged,
                        last_new, saturated, int(seed))


def same_set(a: np.ndarray, b: np.ndarray, length: float) -> bool:
    """Whether two sets of realizations (K, n, m) are the same classes (Procrustes, SAME_TOL)."""
    if len(a) != len(b):
        return False
    return all(len(b) and procrustes_distances(q, b).min() <= SAME_TOL * length for q in a)


def is_rigid(q: np.ndarray, f: Formation) -> bool:
    """Whether the framework (G*, q) is infinitesimally rigid."""
    return rigidity_report(q, f.edges).infinitesimally_rigid


def vertex_addition_count(f: Formation) -> int | None:
    """|Amb(F*)| that the graph alone implies, or None: 2^(n-m-1) - 1 when the graph is K_{m+1} grown
    by vertex additions each onto m agents that are pairwise neighbours (each new agent then has
    two mirror positions, generically distinct); None for any other graph."""
    adjacent = {frozenset(e) for e in f.edges}
    left = set(range(1, f.n + 1))
    while len(left) > f.m + 1:
        degree = {v: [u for u in left if frozenset((u, v)) in adjacent] for v in left}
        v = next((v for v in sorted(left) if len(degree[v]) == f.m
                  and all(frozenset((a, b)) in adjacent for a in degree[v] for b in degree[v] if a < b)), None)
        if v is None:
            return None
        left.remove(v)
    if any(frozenset((a, b)) not in adjacent for a in left for b in left if a < b):
        return None
    return 2 ** (f.n - f.m - 1) - 1
