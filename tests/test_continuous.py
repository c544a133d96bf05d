"""The continuous method's closed loop: its analytic Jacobian, its vector field against the
controller's, and its vectorized outputs against the per-sample edge views."""
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from ppc_formation_ros.core import laws
from ppc_formation_ros.core.controller import FormationController
from ppc_formation_ros.core.scenario import random_formation_scenario
from ppc_formation_ros.core.simulate import ATOL, MAX_STEP, RTOL, _ClosedLoop, leader_term, simulate


def state_near_target(sc, t, rng):
    """x = (q, D_hat): q = q* plus noise, shrunk until every edge is well inside the funnel at
    t (|eta / rho| < b / 2); D_hat in [0.1, 1) for robust_conventional."""
    f = sc.initial_funnel()
    i, j = sc.formation.edge_index
    q_star = np.asarray(sc.formation.q_star)
    noise = rng.normal(size=q_star.shape)
    for scale in 0.1 * 0.5 ** np.arange(40):
        q = q_star + scale * noise
        eta_hat = (np.sum((q[i] - q[j]) ** 2, axis=1) - f.d ** 2) / f.rho(t)
        if np.all((eta_hat < 0.5 * f.b_up) & (eta_hat > -0.5 * f.b_lo)):
            break
    else:
        pytest.fail("no state inside the funnel")
    x = q.ravel()
    if sc.law == "robust_conventional":
        x = np.concatenate([x, rng.uniform(0.1, 1.0, size=q.size)])
    return x


def central_difference(fun, t, x, h=1e-6):
    """dF/dx by central differences with one Richardson step: error O(h^4)."""
    def diff(step_size):
        jac = np.empty((x.size, x.size))
        for c in range(x.size):
            step = step_size * max(1.0, abs(x[c]))
            xp, xm = x.copy(), x.copy()
            xp[c] += step
            xm[c] -= step
            jac[:, c] = (fun(t, xp) - fun(t, xm)) / (2.0 * step)
        return jac
    return (4.0 * diff(h / 2) - diff(h)) / 3.0


def assert_jacobian_matches(sc, t, x):
    loop = _ClosedLoop(sc)
    jac = loop.jacobian(t, x)
    fd = central_difference(loop.rhs, t, x)
    rows = np.arange(x.size)
    if loop.robust:  # D_hat' = w |k s| - theta D_hat has a kink at s = 0: differences across it are meaningless
        q = x[: sc.n * sc.m].reshape(sc.n, sc.m)
        i, j = sc.formation.edge_index
        eta = np.sum((q[i] - q[j]) ** 2, axis=1) - sc.formation.d ** 2
        s = laws.agent_edge_sum(eta, q[i] - q[j], (i, j), sc.n).ravel()
        rows = rows[np.concatenate([np.ones(s.size, dtype=bool), np.abs(s) > 1e-3])]
    scale = max(1.0, np.abs(jac).max())
    np.testing.assert_allclose(jac[rows], fd[rows], rtol=1e-6, atol=1e-6 * scale)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.sampled_from([2, 3]), extra=st.integers(2, 5),
       law=st.sampled_from(["ppc", "ppc_exact", "conventional", "robust_conventional"]), t=st.floats(0.0, 20.0))
def test_the_analytic_jacobian_equals_a_central_difference_of_the_vector_field(seed, m, extra, law, t):
    sc = random_formation_scenario(m + extra, m, seed, law=law)
    f = sc.initial_funnel()
    # about 1 seed in 600 places two agents 2 cm apart, with a funnel 1e-6 wide (gains ~1e8)
    assume(min(f.b_up.min(), f.b_lo.min()) > 1e-2)
    assert_jacobian_matches(sc, t, state_near_target(sc, t, np.random.default_rng(seed)))


@pytest.mark.parametrize("name,law", [("pentagon", "ppc"), ("pentagon", "conventional"),
                                      ("pentagon", "robust_conventional"), ("tetrahedron", "ppc"),
                                      ("maneuver", "ppc")])
@pytest.mark.parametrize("t", [0.0, 2.0, 20.0])
def test_the_paper_scenarios_jacobian_equals_a_central_difference(name, law, t, request):
    """Also at t = 20 s, where rho ~ rho_inf and the PPC loop is at its stiffest (-3.6e4 1/s)."""
    sc = request.getfixturevalue(name).with_overrides(law=law)
    assert_jacobian_matches(sc, t, state_near_target(sc, t, np.random.default_rng(3)))


@pytest.mark.parametrize("name,law", [("pentagon", "ppc"), ("pentagon", "robust_conventional"),
                                      ("maneuver", "ppc"), ("maneuver", "robust_conventional")])
def test_the_vector_field_is_the_controllers_for_one_sample_and_for_a_stack(name, law, request):
    """F(t, x) = FormationController.command (dt = 0) + disturbance + leader term, sample by
    sample, and the stacked (vectorized) evaluation gives the same numbers."""
    sc = request.getfixturevalue(name).with_overrides(law=law)
    loop, ctrl, dist = _ClosedLoop(sc), FormationController(sc, law, 0.0), sc.scaled_disturbance()
    rng = np.random.default_rng(5)
    ts = np.array([0.0, 0.7, 3.0, 19.5])
    xs = np.array([state_near_target(sc, t, rng) for t in ts])
    nm = sc.n * sc.m
    q = xs[:, :nm].reshape(-1, sc.n, sc.m)
    d_hat = xs[:, nm:].reshape(-1, sc.n, sc.m) if law == "robust_conventional" else [None] * len(ts)
    expected = np.array([ctrl.command(t, qk, dk)[0] + leader_term(sc, t) + dist.value(t)
                         for t, qk, dk in zip(ts, q, d_hat)])
    single = np.array([loop.rhs(t, x)[:nm].reshape(sc.n, sc.m) for t, x in zip(ts, xs)])
    stacked = loop.velocity(ts, q, None if law != "robust_conventional" else d_hat)[0]
    tol = 1e-12 * max(1.0, np.abs(expected).max())
    np.testing.assert_allclose(single, expected, rtol=0, atol=tol)
    np.testing.assert_allclose(stacked, expected, rtol=0, atol=tol)
    if law == "robust_conventional":
        s = np.array([ctrl.command(t, qk, dk)[2] for t, qk, dk in zip(ts, q, d_hat)])
        rate = np.array([loop.rhs(t, x)[nm:] for t, x in zip(ts, xs)])
        np.testing.assert_allclose(rate, laws.robust_dhat_rate(s, d_hat, sc.robust).reshape(len(ts), -1),
                                   rtol=0, atol=tol)


def test_the_outputs_equal_the_per_sample_edge_views_and_vector_field(maneuver):
    traj = simulate(maneuver.with_overrides(duration=1.0))
    ctrl = FormationController(maneuver, maneuver.law, 0.0)
    views = [ctrl.command(t, q)[1] for t, q in zip(traj.t, traj.q)]
    for key in ("e", "e_upper", "e_lower"):
        np.testing.assert_allclose(getattr(traj, key), [getattr(v, key) for v in views], rtol=0, atol=1e-12)
    cv = [(ctrl.command(t, q)[0] + leader_term(maneuver, t)).mean(axis=0) for t, q in zip(traj.t, traj.q)]
    np.testing.assert_allclose(traj.centroid_velocity, cv, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(traj.cv_t, traj.t)
    np.testing.assert_allclose(traj.v_d, [maneuver.v_d.value(t) for t in traj.t], rtol=0, atol=1e-15)


@pytest.mark.parametrize("law", ["ppc", "robust_conventional"])
def test_lsoda_with_the_analytic_jacobian_matches_lsoda_with_finite_differences(pentagon, law):
    """Same solution to the solver's tolerance, with fewer evaluations of the vector field."""
    sc = pentagon.with_overrides(law=law, duration=6.0)
    loop = _ClosedLoop(sc)
    x0 = np.concatenate([sc.q0.ravel(), np.zeros(sc.n * sc.m)]) if law == "robust_conventional" else sc.q0.ravel()
    t = np.linspace(0.0, sc.duration, 61)
    kw = dict(method="LSODA", rtol=RTOL, atol=ATOL, max_step=MAX_STEP, t_eval=t)
    analytic = solve_ivp(loop.rhs, (0.0, sc.duration), x0, jac=loop.jacobian, **kw)
    fd = solve_ivp(loop.rhs, (0.0, sc.duration), x0, **kw)
    assert analytic.status == 0 and fd.status == 0 and analytic.njev > 0
    np.testing.assert_allclose(analytic.y, fd.y, rtol=0, atol=1e-6)
    assert analytic.nfev < fd.nfev
