import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppc_formation_ros.core import funnel as fn

finite = dict(allow_nan=False, allow_infinity=False)


def test_algorithm1_branches():
    d, r_sij, r_cij, mu, mu_up, mu_lo = 1.0, 0.4, 5.0, 0.12, 0.3, 0.3
    # e(0) >= 0, small: both bounds |e|+mu
    assert fn.algorithm1(0.1, d, r_sij, r_cij, mu, mu_up, mu_lo) == pytest.approx((0.22, 0.22))
    # e(0) >= 0, large: upper |e|+mu, lower capped by mu_lower
    assert fn.algorithm1(1.0, d, r_sij, r_cij, mu, mu_up, mu_lo) == pytest.approx((1.12, 0.3))
    # e(0) >= 0 beyond the sensing limit: upper capped at r_cij - d
    assert fn.algorithm1(4.5, d, r_sij, r_cij, mu, mu_up, mu_lo) == pytest.approx((4.0, 0.3))
    # e(0) < 0, small: both |e|+mu
    assert fn.algorithm1(-0.1, d, r_sij, r_cij, mu, mu_up, mu_lo) == pytest.approx((0.22, 0.22))
    # e(0) < 0, large: upper capped by mu_upper, lower by d - r_sij
    assert fn.algorithm1(-0.55, d, r_sij, r_cij, mu, mu_up, mu_lo) == pytest.approx((0.3, 0.6))


def test_inadmissible_initial_errors_are_rejected():
    spec = fn.PerformanceSpec(mu=0.12, mu_upper=0.3, mu_lower=0.3, rho0=1, rho_inf=0.03, a=1)
    with pytest.raises(fn.InadmissibleInitialState, match="connectivity"):
        fn.funnel_from_initial_errors(np.array([4.5]), np.array([1.0]), 0.4, 5.0, spec)
    with pytest.raises(fn.InadmissibleInitialState, match="collision"):
        fn.funnel_from_initial_errors(np.array([-0.7]), np.array([1.0]), 0.4, 5.0, spec)


@settings(max_examples=300, deadline=None)
@given(e0=st.floats(-0.59, 3.9, **finite), d=st.floats(1.0, 1.0), mu=st.floats(1e-3, 1.0),
       mu_up=st.floats(1e-3, 4.0), mu_lo=st.floats(1e-3, 0.6))
def test_funnel_keeps_the_lower_bound_above_collision_and_contains_e0(e0, d, mu, mu_up, mu_lo):
    """The paper's edge case: e_lo(0) may never reach d. With mu_lower <= d - r_sij (validated by
    the scenario loader) Algorithm 1 keeps e_lo(t) <= d - r_sij < d, so b_lo < d^2 and the square
    root of eq. (ppb_e) is real for all t; and e(0) is strictly inside."""
    r_sij, r_cij = 0.4, 5.0
    spec = fn.PerformanceSpec(mu=mu, mu_upper=mu_up, mu_lower=mu_lo, rho0=1.0, rho_inf=0.03, a=1.0)
    f = fn.funnel_from_initial_errors(np.array([e0]), np.array([d]), r_sij, r_cij, spec)
    assert f.e_lo0[0] <= d - r_sij < d
    assert f.b_lo[0] < d * d
    assert f.e_up0[0] <= r_cij - d
    for t in (0.0, 0.5, 3.0, np.inf):
        assert np.isfinite(f.e_lower(t)).all() and np.isfinite(f.e_upper(t)).all()
    np.testing.assert_allclose(f.e_upper(0.0), f.e_up0, rtol=1e-12)
    np.testing.assert_allclose(f.e_lower(0.0), f.e_lo0, rtol=1e-9, atol=1e-12)
    assert -f.e_lower(0.0)[0] < fn.quantize_initial_error(e0) < f.e_upper(0.0)[0]


@settings(max_examples=300, deadline=None)
@given(e0=st.floats(-0.5, 2.0, **finite), rs=st.lists(st.floats(0.0, 0.3), min_size=2, max_size=2),
       rc=st.lists(st.floats(3.0, 6.0), min_size=2, max_size=2), rule=st.sampled_from(fn.RC_RULES),
       angle=st.floats(0, 2 * np.pi), mu=st.floats(1e-3, 0.5))
def test_algorithm1_is_symmetric_in_i_and_j_to_the_bit(e0, rs, rc, rule, angle, mu):
    """Each endpoint computes the edge's bounds from its own measurement (in its own rotated
    frame) and its own and the neighbour's radii: the results are bit-identical."""
    d = 1.5
    v = np.array([np.cos(angle), np.sin(angle)]) * (d + e0)
    c, s = np.cos(1.234), np.sin(1.234)
    rot = np.array([[c, -s], [s, c]])
    dist_i = np.linalg.norm(v)  # agent i, identity frame
    dist_j = np.linalg.norm(rot.T @ -v)  # agent j, a rotated frame
    spec = fn.PerformanceSpec(mu=mu, mu_upper=0.3, mu_lower=0.3, rho0=1.0, rho_inf=0.03, a=1.0)
    out = []
    for (rsa, rsb, rca, rcb, dist) in ((rs[0], rs[1], rc[0], rc[1], dist_i), (rs[1], rs[0], rc[1], rc[0], dist_j)):
        r_sij, r_cij = fn.combined_radii(rsa, rsb, rca, rcb, rule)
        try:
            f = fn.funnel_from_initial_errors(np.array([dist - d]), np.array([d]), r_sij, r_cij, spec)
            out.append((f.e_up0[0], f.e_lo0[0], f.b_up[0], f.b_lo[0]))
        except fn.InadmissibleInitialState:
            out.append("inadmissible")
    assert out[0] == out[1]


def test_rc_rules_differ_as_documented():
    assert fn.combined_radii(0.2, 0.3, 5.0, 4.0, "algorithm") == (0.5, 4.0)
    assert fn.combined_radii(0.2, 0.3, 5.0, 4.0, "section3") == (0.5, min(5.0 + 0.3, 4.0 + 0.2))
    with pytest.raises(ValueError):
        fn.combined_radii(0.2, 0.3, 5.0, 4.0, "nope")


@given(eta_hat=st.floats(-0.99, 0.99, **finite))
def test_transform_is_increasing_zero_at_zero_and_xi_is_its_derivative(eta_hat):
    b_up, b_lo, rho = 1.3, 0.7, 0.4
    eta_hat = eta_hat * (b_up if eta_hat > 0 else b_lo)
    assert fn.transform(0.0, b_up, b_lo) == 0.0
    h = 1e-7
    dsig = (fn.transform(eta_hat + h, b_up, b_lo) - fn.transform(eta_hat - h, b_up, b_lo)) / (2 * h)
    # eq. (sigmaij_dot): d sigma / d eta = (1/2) xi  (with eta = rho eta_hat)
    assert dsig / rho == pytest.approx(0.5 * fn.xi(eta_hat, rho, b_up, b_lo), rel=1e-5)
    assert dsig > 0


def test_transform_is_nan_outside_the_funnel():
    assert np.isnan(fn.transform(1.5, 1.0, 1.0)) and np.isnan(fn.transform(-1.5, 1.0, 1.0))
    assert not fn.inside(1.0, 1.0, 1.0) and fn.inside(0.99, 1.0, 1.0)


def test_bounds_decrease_to_their_limits():
    spec = fn.PerformanceSpec(mu=0.12, mu_upper=0.3, mu_lower=0.3, rho0=1, rho_inf=0.03, a=1)
    f = fn.funnel_from_initial_errors(np.array([0.2, -0.2]), np.array([1.2, 1.2]), 0.4, 5.0, spec)
    t = np.linspace(0, 20, 200)[:, None]
    up, lo = f.e_upper(t), f.e_lower(t)
    assert np.all(np.diff(up, axis=0) < 0) and np.all(np.diff(lo, axis=0) < 0)
    assert np.all(up[-1] > 0) and np.all(lo[-1] > 0)
    np.testing.assert_allclose(f.rho(np.inf), 0.03)
