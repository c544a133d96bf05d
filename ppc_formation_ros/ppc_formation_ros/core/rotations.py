"""The agents' local frame rotations R_i (local -> world), drawn once per run."""
from __future__ import annotations

import numpy as np


def draw_rotations(n: int, m: int, seed: int | None) -> np.ndarray:
    """(n, m, m): identity when seed is None, else independent uniform rotations on SO(m)
    (Haar measure: a uniform angle in 2D, scipy's uniform Rotation.random in 3D)."""
    if seed is None:
        return np.broadcast_to(np.eye(m), (n, m, m)).copy()
    rng = np.random.default_rng(seed)
    if m == 2:
        a = rng.uniform(0.0, 2.0 * np.pi, size=n)
        c, s = np.cos(a), np.sin(a)
        return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    # imported here: scipy.spatial is slow to import, and the world node, which needs it only
    # for 3D rotated frames, starts with every other process of a run on a small machine
    from scipy.spatial.transform import Rotation

    return Rotation.random(n, random_state=rng).as_matrix()


def local_measurements(q: np.ndarray, rotations: np.ndarray, agent: int, neighbors) -> np.ndarray:
    """(deg, m): z_ij = R_i^T (q_j - q_i) for j in `neighbors` (1-based ids)."""
    idx = np.asarray(neighbors, dtype=np.intp) - 1
    return (q[idx] - q[agent - 1]) @ rotations[agent - 1]
