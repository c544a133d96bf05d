"""The feasibility analysis: its numbers against independent measurements, and its predictions
against simulation on the bundled scenarios."""
import numpy as np
import pytest

from ppc_formation_ros.core import laws
from ppc_formation_ros.core.feasibility import _lambda_max, _secant_gain, analyze
from ppc_formation_ros.core.metrics import summarize
from ppc_formation_ros.core.simulate import simulate


@pytest.mark.parametrize("name,t,expected", [("pentagon", 2.0, 1241), ("pentagon", 20.0, 35835),
                                             ("tetrahedron", 10.0, 2594)])
def test_exact_law_stiffness_matches_the_independent_measurement(name, t, expected, request):
    """shared/notes/sampled_data.md §2: the fastest closed-loop eigenvalue of the exact law,
    measured from the Jacobian along the continuous solution. Ours is the linearization at q*."""
    sc = request.getfixturevalue(name)
    lam = _lambda_max(sc.formation.q_star, sc.formation.edges, sc.k_ppc * _secant_gain(sc.initial_funnel(), t))
    assert lam == pytest.approx(expected, rel=0.05)


def test_exact_law_needs_a_56_us_period_at_the_end_of_the_pentagon(pentagon):
    rep = analyze(pentagon, 1000.0, "ppc_exact")
    assert not rep.stable and 2.0 < rep.unstable_from < 2.6
    assert 1.0 / rep.rate_needed_for_stability == pytest.approx(56e-6, rel=0.05)


def test_aware_law_cap_puts_the_fastest_mode_at_kappa(pentagon, tetrahedron):
    for sc in (pentagon, tetrahedron):
        i, j = sc.formation.edge_index
        deg = np.bincount(np.concatenate([i, j]))
        w = sc.gain_cap_scale * laws.metropolis_weights(deg[i], deg[j])
        q = sc.formation.q_star
        sq = np.sum((q[i] - q[j]) ** 2, axis=1)
        dt = 1e-3
        kg = sc.k_ppc * laws.ppc_gain_cap(sq, sc.k_ppc, dt, w)  # k G at the cap
        assert dt * _lambda_max(q, sc.formation.edges, kg) == pytest.approx(laws.KAPPA, rel=1e-9)


CASES = [("pentagon", s, r) for s in (1.0, 2.0, 4.0) for r in (100.0, 500.0, 1000.0, 2000.0)] + \
        [("tetrahedron", 1.0, r) for r in (100.0, 200.0, 500.0, 1000.0)] + [("maneuver", 1.0, r) for r in (500.0, 1000.0, 2000.0)]


@pytest.mark.parametrize("name,scale,rate", CASES)
def test_funnel_prediction_is_right_against_simulation(name, scale, rate, request):
    """infeasible => the aware law's sampled run leaves the funnel; feasible => it stays inside."""
    sc = request.getfixturevalue(name).with_overrides(method="sampled", rate_hz=rate, disturbance_scale=scale, law="ppc")
    rep = analyze(sc)
    s = summarize(simulate(sc))
    assert np.isfinite(s["min_funnel_margin"])
    if rep.verdict == "infeasible":
        assert s["funnel_violation_samples"] > 0, rep.lines()
        first = min(e.infeasible_from for e in rep.edges if e.infeasible_from is not None)
        assert first < sc.duration
    elif rep.verdict == "feasible":
        assert s["min_funnel_margin"] > 0, rep.lines()
    assert s["final_shape_error"] < 0.05 or rep.verdict == "infeasible"


@pytest.mark.parametrize("name,rate", [("pentagon", 1000.0), ("tetrahedron", 100.0), ("tetrahedron", 2000.0)])
def test_stability_prediction_of_the_exact_law_against_simulation(name, rate, request):
    sc = request.getfixturevalue(name).with_overrides(method="sampled", rate_hz=rate, law="ppc_exact")
    rep = analyze(sc)
    s = summarize(simulate(sc))
    if rep.stable and rep.funnel_feasible:
        assert s["min_funnel_margin"] > 0
    else:
        assert s["funnel_violation_samples"] > 0
        assert np.all(np.isfinite(simulate(sc).q))  # a naive law fails safely: bounded, never NaN
    if not rep.stable:
        # it leaves the funnel after the loop went unstable, not before
        traj = simulate(sc)
        margins = np.nan_to_num(np.minimum(traj.e - traj.e_lower, traj.e_upper - traj.e), nan=-1)
        first_exit = traj.t[np.argmax(np.any(margins <= 0, axis=1))]
        assert first_exit >= rep.unstable_from - 0.05


def test_declared_bound_and_the_suggested_fixes_work(pentagon):
    sc = pentagon.with_overrides(method="sampled", disturbance_scale=4.0, rate_hz=1000.0)
    rep = analyze(sc)
    bad = [e for e in rep.edges if e.infeasible_from is not None]
    assert [e.edge for e in bad] == [(2, 3)]
    # the suggested rate fixes it, and so does the suggested rho_inf
    assert analyze(sc, rate_hz=bad[0].rate_needed * 1.01).funnel_feasible
    import dataclasses
    wider = dataclasses.replace(sc, performance=dataclasses.replace(sc.performance, rho_inf=bad[0].rho_inf_needed * 1.01))
    assert analyze(wider).funnel_feasible
    declared = analyze(pentagon, 1000.0, declared_bound=10.0)
    assert declared.disturbance_source.startswith("a declared bound") and not declared.funnel_feasible
