"""Kabsch alignment of the target shape (the markers' ghost)."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ppc_formation_ros.core.alignment import align_target, kabsch


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), m=st.sampled_from([2, 3]), n=st.integers(3, 8))
def test_kabsch_recovers_a_rigid_motion(seed, m, n):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, m))
    r = Rotation.random(random_state=seed).as_matrix()[:m, :m] if m == 3 else \
        np.array([[np.cos(a := rng.uniform(-np.pi, np.pi)), -np.sin(a)], [np.sin(a), np.cos(a)]])
    t = rng.normal(size=m)
    q = p @ r.T + t
    r_hat, t_hat = kabsch(p, q)
    assert np.isclose(np.linalg.det(r_hat), 1.0)
    np.testing.assert_allclose(r_hat, r, atol=1e-8)
    np.testing.assert_allclose(t_hat, t, atol=1e-8)
    np.testing.assert_allclose(align_target(p, q), q, atol=1e-8)


def test_a_mirrored_formation_does_not_match_its_ghost():
    """Reflections are excluded: the flipped pentagon stays visibly off its aligned target."""
    ang = 2 * np.pi * np.arange(5) / 5
    q_star = np.column_stack([np.cos(ang), np.sin(ang)])
    q_star[0] *= 1.3  # not mirror-symmetric
    mirrored = q_star * np.array([1.0, -1.0]) + [2.0, 1.0]
    ghost = align_target(q_star, mirrored)
    assert np.linalg.det(kabsch(q_star, mirrored)[0]) > 0
    assert np.max(np.linalg.norm(ghost - mirrored, axis=1)) > 0.1
    # the same shape rotated is matched exactly
    rot = q_star @ np.array([[0.0, -1.0], [1.0, 0.0]]).T + [2.0, 1.0]
    np.testing.assert_allclose(align_target(q_star, rot), rot, atol=1e-12)

