"""Properties of the laws: frame invariance, decentralization, and the stacked form."""
import dataclasses

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ppc_formation_ros.core import funnel as fn
from ppc_formation_ros.core import laws
from ppc_formation_ros.core.controller import AgentController, AgentSpec, FormationController
from ppc_formation_ros.core.formation import rigidity_matrix
from ppc_formation_ros.core.scenario import random_formation_scenario
from ppc_formation_ros.core.simulate import leader_term, plant_step, sample_time, simulate


def random_rotation(m, rng):
    if m == 2:
        a = rng.uniform(0, 2 * np.pi)
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return Rotation.random(random_state=rng).as_matrix()


def random_scenario(n, m, seed, law="ppc_exact"):
    return random_formation_scenario(n, m, seed, law=law)


def local_measurements(sc, q, rotations, agent):
    nb = sc.formation.neighbors(agent)
    return np.array([rotations[agent - 1].T @ (q[j - 1] - q[agent - 1]) for j in nb])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.sampled_from([2, 3]), law=st.sampled_from(["ppc_exact", "ppc", "conventional"]),
       t=st.floats(0.0, 0.3))
def test_rotating_the_measurements_rotates_the_command(seed, m, law, t):
    """R_i^T-rotated measurements give the R_i^T-rotated local command (paper Remark 6)."""
    sc = random_scenario(m + 3, m, seed, law)
    rng = np.random.default_rng(seed)
    for agent in range(1, sc.n + 1):
        spec = AgentSpec.from_scenario(sc, agent)
        rel = local_measurements(sc, sc.q0, [np.eye(m)] * sc.n, agent)
        rot = random_rotation(m, rng)
        a, b = AgentController(spec), AgentController(spec)
        a.command(0.0, rel), b.command(0.0, rel @ rot)  # Algorithm 1 at t = 0 in both frames
        u, _ = a.command(t, rel)
        u_rot, _ = b.command(t, rel @ rot)  # rows are measurements: (R^T x)^T = x^T R
        np.testing.assert_allclose(u_rot, rot.T @ u, atol=1e-12 * max(1.0, np.abs(u).max()))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.sampled_from([2, 3]), law=st.sampled_from(["ppc_exact", "conventional"]),
       t=st.floats(0.0, 0.3))
def test_per_agent_form_stacked_equals_the_stacked_form(seed, m, law, t):
    """eq. (u_single_decen_frame) stacked over agents equals eq. (u_single) u = -R^T xi K sigma,
    written here literally with the dense rigidity matrix."""
    sc = random_scenario(m + 4, m, seed, law)
    rng = np.random.default_rng(seed)
    rots = [random_rotation(m, rng) for _ in range(sc.n)]
    per_agent = []
    for agent in range(1, sc.n + 1):
        c = AgentController(AgentSpec.from_scenario(sc, agent, dt=0.0))
        rel = local_measurements(sc, sc.q0, rots, agent)
        c.command(0.0, rel)
        per_agent.append(rots[agent - 1] @ c.command(t, rel)[0])
    f = sc.initial_funnel()
    q = sc.q0
    i, j = sc.formation.edge_index
    eta = np.sum((q[i] - q[j]) ** 2, axis=1) - f.d ** 2
    if law == "ppc_exact":
        rho = f.rho(t)
        eh = eta / rho
        g = fn.xi(eh, rho, f.b_up, f.b_lo) * fn.transform(eh, f.b_up, f.b_lo)
        assume(np.all(np.isfinite(g)))  # the law is defined only inside the funnel (q0 may leave it by t)
    else:
        g = eta
    literal = -(rigidity_matrix(q, sc.formation.edges).T @ (sc.k_for(law) * g)).reshape(sc.n, m)
    np.testing.assert_allclose(np.array(per_agent), literal, atol=1e-12 * max(1.0, np.abs(literal).max()))
    stacked, _, _ = FormationController(sc, law, 0.0).command(t, q)
    np.testing.assert_allclose(stacked, literal, atol=1e-12 * max(1.0, np.abs(literal).max()))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.sampled_from([4, 9, 40, 60]), m=st.sampled_from([2, 3]),
       law=st.sampled_from(["ppc", "robust_conventional"]))
def test_the_offline_loops_velocity_is_the_commands_and_dense_or_sparse_edge_sums_are_r_transposed(seed, n, m, law):
    """`velocity` (what the offline loop calls) is `command` without its edge view, and the edge
    sum operator, dense up to DENSE_EDGE_SUM_MAX entries and sparse past it (both sizes drawn
    here), applies R(q)^T as the literal rigidity matrix does."""
    sc = random_scenario(n, m, seed, law)
    c = FormationController(sc, law, 1e-3)
    rng = np.random.default_rng(seed)
    q, d_hat = sc.q0 + 0.01 * rng.standard_normal(sc.q0.shape), rng.uniform(0.0, 1.0, sc.q0.shape)
    u, view, s = c.command(0.01, q, d_hat)
    u2, s2 = c.velocity(0.01, q, d_hat)
    np.testing.assert_array_equal(u, u2)
    assert (s is None and s2 is None) or np.array_equal(s, s2)
    assert view.e.shape == (len(sc.formation.edges),)
    op = laws.edge_sum_operator(sc.formation.edge_index, n)
    assert isinstance(op, np.ndarray) == (n * len(sc.formation.edges) <= laws.DENSE_EDGE_SUM_MAX)
    v = rng.standard_normal(len(sc.formation.edges))
    i, j = sc.formation.edge_index
    literal = (rigidity_matrix(q, sc.formation.edges).T @ v).reshape(n, m)
    np.testing.assert_allclose(laws.agent_edge_sum(v, q[i] - q[j], sc.formation.edge_index, n, op), literal,
                               rtol=0, atol=1e-12 * max(1.0, np.abs(literal).max()))


@pytest.mark.parametrize("name,law", [("pentagon", "ppc"), ("pentagon", "ppc_exact"), ("tetrahedron", "ppc"),
                                      ("maneuver", "ppc"), ("pentagon", "conventional"),
                                      ("pentagon", "robust_conventional")])
def test_agents_in_identity_frames_reproduce_the_stacked_sampled_simulator(name, law, request):
    """Driving n AgentControllers (what the agent nodes run) through the same plant steps as the
    offline `sampled` method gives the same trajectory, to rounding."""
    sc = request.getfixturevalue(name).with_overrides(method="sampled", duration=0.5, law=law)
    _assert_agents_match(sc, [np.eye(sc.m)] * sc.n, 1e-12)


@pytest.mark.parametrize("name", ["pentagon", "tetrahedron", "maneuver"])
def test_agents_in_random_frames_reproduce_the_stacked_sampled_simulator(name, request):
    sc = request.getfixturevalue(name).with_overrides(method="sampled", duration=0.5, law="ppc")
    rng = np.random.default_rng(7)
    _assert_agents_match(sc, [random_rotation(sc.m, rng) for _ in range(sc.n)], 1e-11)


def _assert_agents_match(sc, rots, tol):
    ref = simulate(sc)
    ctrls = [AgentController(AgentSpec.from_scenario(sc, a)) for a in range(1, sc.n + 1)]
    dist = sc.scaled_disturbance()
    q = sc.q0.copy()
    for k in range(sc.steps):
        t0, t1 = sample_time(k, sc.rate_hz), sample_time(k + 1, sc.rate_hz)
        u = np.array([rots[a - 1] @ ctrls[a - 1].command(t0, local_measurements(sc, q, rots, a))[0]
                      for a in range(1, sc.n + 1)])
        q = plant_step(q, t0, t1, u + leader_term(sc, t0), dist)
        np.testing.assert_allclose(q, ref.q[k + 1], atol=tol, rtol=0)


def test_robust_conventional_baseline_depends_on_the_frame(pentagon):
    """Documented limitation of the §6.2 baseline: tanh and |.| act per coordinate, so rotating
    an agent's frame changes its command by more than a rotation."""
    sc = pentagon.with_overrides(law="robust_conventional")
    spec = AgentSpec.from_scenario(sc, 1)
    rel = local_measurements(sc, sc.q0, [np.eye(2)] * sc.n, 1)
    rot = random_rotation(2, np.random.default_rng(0))
    a = AgentController(spec, d_hat=np.array([0.5, 0.2]))
    b = AgentController(spec, d_hat=np.array([0.5, 0.2]))
    ua, ub = a.command(0.0, rel)[0], b.command(0.0, rel @ rot)[0]
    assert np.max(np.abs(ub - rot.T @ ua)) > 1e-3


def test_aware_law_equals_the_exact_law_below_its_cap_and_is_finite_everywhere(pentagon):
    f = pentagon.initial_funnel()
    eta = np.linspace(-0.2, 0.2, 7)
    sq = (f.d ** 2 + eta)
    exact = laws.ppc_exact_edge_gain(eta, 0.0, f)
    big_dt = laws.ppc_aware_edge_gain(eta, 0.0, f, sq, 0.3, 1.0, 0.3)
    tiny_dt = laws.ppc_aware_edge_gain(eta, 0.0, f, sq, 0.3, 1e-9, 0.3)
    np.testing.assert_array_equal(tiny_dt, exact)
    assert np.all(np.abs(big_dt) <= np.abs(exact)) and np.any(big_dt != exact)
    wild = np.array([-1e9, -50.0, 50.0, 1e9, np.inf, -np.inf, np.nan])
    g = laws.ppc_aware_edge_gain(wild, 0.0, dataclasses.replace(f.select(slice(0, 1))), 1.0, 0.3, 1e-3, 0.3)
    assert np.all(np.isfinite(g))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.sampled_from([2, 3]),
       law=st.sampled_from(list(laws.LAWS)), dt=st.sampled_from([0.0, 1e-3, 0.01]),
       t=st.floats(0.0, 30.0), spread=st.sampled_from([0.01, 0.3, 3.0]))
def test_the_float_path_of_an_agent_equals_its_array_path(seed, m, law, dt, t, spread):
    """An agent evaluates its few edges on Python floats (laws.edge_gain_scalar); that must give
    the array law's numbers, inside the funnel and outside it (large spreads leave it)."""
    if law in ("ppc", "robust_conventional") and dt == 0.0:
        dt = 1e-3  # the aware law is sampled by definition (its continuous form is ppc_exact),
        # and the agent's robust law integrates its D_hat over a period
    sc = random_scenario(m + 3, m, seed, law)
    rng = np.random.default_rng(seed)
    for agent in range(1, sc.n + 1):
        spec = AgentSpec.from_scenario(sc, agent, dt=dt)
        rel0 = local_measurements(sc, sc.q0, [np.eye(m)] * sc.n, agent)
        floats, arrays = AgentController(spec), AgentController(spec)
        floats.command(0.0, rel0), arrays.command(0.0, rel0)  # Algorithm 1 (array path) in both
        rel = rel0 + spread * rng.standard_normal(rel0.shape)
        d_hat0 = arrays.d_hat.copy()  # robust_conventional's state after Algorithm 1's sample
        u_f, v_f = floats.command(t, rel)
        u_a, v_a = arrays._command_arrays(t, rel)
        d_hat_a, arrays.d_hat = arrays.d_hat, d_hat0
        # The paths sum |q~|^2 in different orders (a loop, einsum), so their squared lengths may
        # differ by a few ulps. Near a funnel's edge the gain, e = |q~| - d (when e << d) and the
        # margin magnify that: allow what lengths larger by 4 ulps change in the array path.
        u_p, v_p = arrays._command_arrays(t, rel * (1.0 + 4 * np.finfo(float).eps))
        _assert_close_within(floats.d_hat, d_hat_a, arrays.d_hat)
        scale = max(1.0, np.nanmax(np.abs(u_a)) if np.isfinite(u_a).any() else 1.0)
        _assert_close_within(u_f, u_a, u_p, atol=1e-12 * scale)
        for name in ("e", "e_upper", "e_lower", "margin"):
            _assert_close_within(getattr(v_f, name), getattr(v_a, name), getattr(v_p, name))


def _assert_close_within(actual, desired, perturbed, rtol=1e-12, atol=1e-14):
    """|actual - desired| <= rtol |desired| + atol + 2 |perturbed - desired|, element by element;
    NaN (outside the funnel, where a law is undefined) only where desired is NaN."""
    actual, desired, perturbed = (np.asarray(x, dtype=float) for x in (actual, desired, perturbed))
    np.testing.assert_array_equal(np.isnan(actual), np.isnan(desired))
    np.testing.assert_array_equal(np.isinf(actual) * np.sign(actual), np.isinf(desired) * np.sign(desired))
    ok = np.isfinite(desired)
    slack = rtol * np.abs(desired) + atol + 2 * np.nan_to_num(np.abs(perturbed - desired), nan=0.0)
    bad = np.abs(actual - desired)[ok] > slack[ok]
    assert not bad.any(), f"{actual[ok][bad]} differ from {desired[ok][bad]} by more than {slack[ok][bad]}"


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.sampled_from([2, 3]), law=st.sampled_from(list(laws.LAWS)),
       spread=st.sampled_from([0.01, 0.3, 3.0]))
def test_an_agents_step_on_floats_equals_its_command(seed, m, law, spread):
    """The node runs `AgentController.step` (plain floats); it must give `command`'s numbers,
    Algorithm 1's first sample and the robust law's adaptive state included."""
    sc = random_scenario(m + 3, m, seed, law)
    rng = np.random.default_rng(seed)
    for agent in range(1, sc.n + 1):
        spec = AgentSpec.from_scenario(sc, agent, dt=1e-3)
        rel0 = local_measurements(sc, sc.q0, [np.eye(m)] * sc.n, agent)
        a, b = AgentController(spec), AgentController(spec)
        for k, t in enumerate((0.0, 0.001, 0.5, 3.0)):
            rel = rel0 + (spread * rng.standard_normal(rel0.shape) if k else 0.0)
            u, view = a.command(t, rel)
            out = b.step(t, rel)
            assert all(isinstance(x, float) for x in out.u) and len(out.u) == m
            np.testing.assert_array_equal(np.array(out.u), u)
            for name in ("e", "e_upper", "e_lower", "margin"):
                np.testing.assert_array_equal(np.array(getattr(out, name)), getattr(view, name))
            assert out.outside == tuple(view.outside)
