"""Rigid alignment of the target shape q* to a formation (Kabsch / orthogonal Procrustes).

The target is defined up to a rigid motion. To draw it as a "ghost" over the current formation,
we move q* by the proper rotation R (det R = +1) and translation that minimise
sum_i |R q*_i + t - q_i|^2. Reflections are excluded on purpose: a formation that converged to
the flipped (mirror) shape, as the robust conventional law does in the paper's §6.2, then
visibly does not match its ghost.
"""
from __future__ import annotations

import numpy as np


def kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with det R = +1 minimising sum_i |R source_i + t - target_i|^2; (n, m) arrays."""
    p = np.asarray(source, dtype=float)
    q = np.asarray(target, dtype=float)
    if p.shape != q.shape or p.ndim != 2:
        raise ValueError(f"kabsch: need two (n, m) arrays of one shape, got {p.shape} and {q.shape}")
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    h = (p - pc).T @ (q - qc)  # m x m cross-covariance
    u, _, vt = np.linalg.svd(h)
    s = np.eye(p.shape[1])
    s[-1, -1] = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ s @ u.T
    return r, qc - r @ pc


def align_target(q_star: np.ndarray, q: np.ndarray) -> np.ndarray:
    """q* moved rigidly (proper rotation + translation) onto the formation q; (n, m)."""
    r, t = kabsch(q_star, q)
    return np.asarray(q_star, dtype=float) @ r.T + t
