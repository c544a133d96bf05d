import numpy as np
import pytest

from ppc_formation_ros.core.formation import (Formation, henneberg_formation, incidence_matrix,
                                              rigidity_matrix, rigidity_report, shape_error)


def test_rigidity_matrix_is_P_transpose_H_bar(pentagon):
    """eq. (rigidmat): R = P^T (H kron I_m), P = blockdiag(q~_ij)."""
    q, edges, m = pentagon.q0, pentagon.formation.edges, 2
    h_bar = np.kron(incidence_matrix(pentagon.n, edges), np.eye(m))
    qt = h_bar @ q.ravel()
    p = np.zeros((len(edges) * m, len(edges)))
    for k in range(len(edges)):
        p[k * m:(k + 1) * m, k] = qt[k * m:(k + 1) * m]
    np.testing.assert_allclose(rigidity_matrix(q, edges), p.T @ h_bar, atol=0)
    # and 2 R q = gradient of the edge function: R q = col(||q~_ij||^2)
    np.testing.assert_allclose(rigidity_matrix(q, edges) @ q.ravel(),
                               np.sum((q[[i - 1 for i, _ in edges]] - q[[j - 1 for _, j in edges]]) ** 2, axis=1))


@pytest.mark.parametrize("name", ["pentagon", "tetrahedron", "maneuver"])
def test_bundled_targets_are_minimally_and_infinitesimally_rigid(name, request):
    sc = request.getfixturevalue(name)
    rep = rigidity_report(sc.formation.q_star, sc.formation.edges)
    assert rep.minimally_and_infinitesimally_rigid
    assert rep.margin > 0.1 and rep.largest_null_singular_value < 1e-9


def test_pentagon_distances_are_the_papers(pentagon):
    d = pentagon.formation.all_distances
    side, diag = np.sqrt(2 * (1 - np.cos(2 * np.pi / 5))), np.sqrt(2 * (1 + np.cos(np.pi / 5)))
    for i, j in [(1, 2), (2, 3), (3, 4), (4, 5), (1, 5)]:
        assert d[i - 1, j - 1] == pytest.approx(side, abs=1e-15)
    for i, j in [(1, 3), (1, 4)]:
        assert d[i - 1, j - 1] == pytest.approx(diag, abs=1e-15)


def test_tetrahedron_distances_are_the_papers(tetrahedron):
    d = tetrahedron.formation.all_distances
    for (i, j), v in {(1, 2): 2.5, (1, 3): 2.5, (1, 4): 2.5, (2, 3): 1.5, (2, 4): 1.5, (3, 4): 1.5}.items():
        assert d[i - 1, j - 1] == pytest.approx(v, abs=1e-12)


def test_collinear_triangle_is_not_infinitesimally_rigid():
    rep = rigidity_report(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), [(1, 2), (2, 3), (1, 3)])
    assert rep.minimally_rigid and not rep.infinitesimally_rigid
    assert rep.margin < 1e-12


def test_a_missing_edge_breaks_rigidity(pentagon):
    rep = rigidity_report(pentagon.formation.q_star, pentagon.formation.edges[:-1])
    assert not rep.infinitesimally_rigid and not rep.minimally_rigid


@pytest.mark.parametrize("m", [2, 3])
def test_henneberg_formations_are_minimally_and_infinitesimally_rigid(m):
    f = henneberg_formation(40, m, seed=3)
    assert f.l == m * 40 - m * (m + 1) // 2
    assert rigidity_report(f.q_star, f.edges).minimally_and_infinitesimally_rigid


def test_shape_error_sees_a_flip_that_edge_errors_miss(pentagon):
    """Reflect agent 5 across the line through its neighbours 1 and 4: every edge keeps its
    length (an ambiguous framework) but the non-edge distances change."""
    q = pentagon.formation.q_star.copy()
    a, b = q[0], q[3]
    n = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
    q[4] = q[4] - 2 * np.dot(q[4] - a, n) * n
    f = Formation(q_star=pentagon.formation.q_star, edges=pentagon.formation.edges)
    i, j = f.edge_index
    assert np.max(np.abs(np.linalg.norm(q[i] - q[j], axis=1) - f.d)) < 1e-12
    assert shape_error(q, f) > 0.5
