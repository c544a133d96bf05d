"""Amb(F*) and the Procrustes distance with reflection (core/ambiguity.py), and Ω_F of hand-made starts."""
import dataclasses

import numpy as np
import pytest

from ppc_formation_ros.core import ambiguity as amb
from ppc_formation_ros.core import study
from ppc_formation_ros.core.formation import Formation, pairwise_distances


def moved(q, angle=0.9, shift=(2.0, -1.0), mirror=False):
    """q rotated (2D), optionally mirrored, and translated: a congruent copy."""
    c, s = np.cos(angle), np.sin(angle)
    r = np.array([[c, -s], [s, c]])
    if mirror:
        r = r @ np.diag([1.0, -1.0])
    return np.asarray(q) @ r.T + shift


def test_the_procrustes_distance_ignores_rotations_translations_and_reflections(pentagon):
    q = np.asarray(pentagon.formation.q_star)
    for mirror in (False, True):
        assert amb.procrustes_distance(moved(q, mirror=mirror), q) < amb.SAME_TOL
    # a deformation is not undone; moving one agent by h costs at most h sqrt(1 - 1/n) (the best translation)
    p = q.copy()
    p[2] += [0.3, 0.0]
    assert 0.1 < amb.procrustes_distance(p, q) <= 0.3 * np.sqrt(0.8) + 1e-12
    assert np.allclose(amb.procrustes_distances(p, np.array([q, moved(q, mirror=True)])), amb.procrustes_distance(p, q))
    # the aligned copy realizes the distance
    assert np.linalg.norm(amb.aligned_to(moved(p, mirror=True), q) - q) == pytest.approx(amb.procrustes_distance(p, q))


@pytest.fixture(scope="module")
def pentagon_amb(pentagon):
    return amb.find_realizations(pentagon.formation, seed=1)


def test_the_pentagons_ambiguous_realizations_are_the_same_set_from_two_seeds(pentagon, pentagon_amb):
    f = pentagon.formation
    a, b = pentagon_amb, amb.find_realizations(f, seed=2)
    # three triangles glued along edges 1-3 and 1-4: 2^(n-3) = 4 shapes up to congruence, q* and 3 flips
    assert a.count == b.count == 3 and a.saturated and b.saturated
    assert amb.same_set(a.realizations, b.realizations, float(np.mean(f.d)))
    i, j = f.edge_index
    for q in a.realizations:
        assert np.allclose(np.linalg.norm(q[i] - q[j], axis=1), f.d, atol=1e-9)
        assert amb.procrustes_distance(q, f.q_star) > 0.5  # not congruent to q*
        assert amb.is_rigid(q, f)
    assert sum(a.hits) + a.iso_hits == a.converged <= a.starts


def test_a_complete_graph_and_a_triangle_have_no_ambiguous_realization(tetrahedron):
    assert amb.find_realizations(tetrahedron.formation, seed=3).count == 0
    triangle = Formation(q_star=np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 1.5]]), edges=((1, 2), (1, 3), (2, 3)))
    found = amb.find_realizations(triangle, seed=3)
    assert found.count == 0 and found.iso_hits == found.converged > 0


def test_a_graph_with_too_few_edges_is_refused():
    square = Formation(q_star=np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),
                       edges=((1, 2), (2, 3), (3, 4), (1, 4)))
    with pytest.raises(ValueError, match="too few"):
        amb.find_realizations(square, seed=0)


def flipped(pentagon):
    """Agent 5 mirrored across the line 1-4: every edge keeps its length."""
    q = np.array(pentagon.formation.q_star)
    a, b = q[0], q[3]
    u = (b - a) / np.linalg.norm(b - a)
    v = q[4] - a
    q[4] = a + 2 * np.dot(v, u) * u - v
    return q


def test_omega_f_holds_at_q_star_fails_at_a_flip_and_flips_once_between(pentagon, pentagon_amb):
    f = pentagon.formation
    found = pentagon_amb.realizations
    flip = flipped(pentagon)
    assert amb.procrustes_distances(flip, found).min() < amb.SAME_TOL  # the search found this flip

    def fields(q):
        return study.start_fields(dataclasses.replace(pentagon, q0=q), found)

    at_star, at_flip = fields(moved(f.q_star, mirror=True)), fields(moved(flip))
    assert at_star["in_omega_f"] and at_star["dist_iso"] < amb.SAME_TOL and at_star["in_omega_i"]
    assert not at_flip["in_omega_f"] and at_flip["dist_amb"] < amb.SAME_TOL
    path = [fields((1 - s) * f.q_star + s * flip) for s in np.linspace(0.0, 1.0, 41)]
    decisions = [p["in_omega_f"] for p in path]
    assert decisions[0] and not decisions[-1]
    assert sum(a != b for a, b in zip(decisions, decisions[1:])) == 1
    k = decisions.index(False)
    assert path[k - 1]["dist_iso"] < path[k - 1]["dist_amb"] and path[k]["dist_iso"] >= path[k]["dist_amb"]


def test_a_start_algorithm_1_refuses_is_outside_omega_i(pentagon, pentagon_amb):
    q0 = np.array(pentagon.formation.q_star)
    q0[4] += [6.0, 0.0]  # edges 1-5 and 4-5 start past r_c
    fields = study.start_fields(dataclasses.replace(pentagon, q0=q0), np.zeros((0, 5, 2)))
    assert not fields["in_omega_i"] and fields["in_omega_f"] and fields["dist_amb"] == np.inf
    # every pair of the found realizations differs: no two classes are one
    found = pentagon_amb.realizations
    keys = [pairwise_distances(q) for q in found]
    assert all(np.max(np.abs(keys[a] - keys[b])) > 1e-3 for a in range(3) for b in range(a))


def test_the_count_a_graph_implies(pentagon, tetrahedron):
    assert amb.vertex_addition_count(pentagon.formation) == 3
    assert amb.vertex_addition_count(tetrahedron.formation) == 0
    # the triangular prism: every agent has three neighbours, so no vertex addition made it
    ang = 2 * np.pi * np.arange(3) / 3
    inner = np.column_stack([np.cos(ang), np.sin(ang)])
    prism = Formation(q_star=np.vstack([inner, 2.5 * inner @ np.array([[0.8, -0.6], [0.6, 0.8]])]),
                      edges=((1, 2), (1, 3), (2, 3), (4, 5), (4, 6), (5, 6), (1, 4), (2, 5), (3, 6)))
    assert amb.vertex_addition_count(prism) is None
