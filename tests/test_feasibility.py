"""The feasibility analysis: its numbers against independent measurements, and its predictions
against simulation on the bundled scenarios."""
import numpy as np
import pytest

from ppc_formation_ros.core import laws
from ppc_formation_ros.core.errors import ScenarioError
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
    else:  # "may or may not hold" (docs/sampled_data_law.md): no claim to test; the aware law is never unstable
        assert rep.verdict == "marginal", rep.lines()
    assert s["final_shape_error"] < 0.05 or rep.verdict == "infeasible"


@pytest.mark.parametrize("name,rate", [("pentagon", 1000.0), ("tetrahedron", 100.0), ("tetrahedron", 2000.0)])
def test_stability_prediction_of_the_exact_law_against_simulation(name, rate, request):
    sc = request.getfixturevalue(name).with_overrides(method="sampled", rate_hz=rate, law="ppc_exact")
    rep = analyze(sc)
    traj = simulate(sc)  # deterministic: one run serves every check
    s = summarize(traj)
    if rep.stable and rep.funnel_feasible:
        assert s["min_funnel_margin"] > 0
    else:
        assert s["funnel_violation_samples"] > 0
        assert np.all(np.isfinite(traj.q))  # a naive law fails safely: bounded, never NaN
    if not rep.stable:
        # it leaves the funnel after the loop went unstable, not before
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


def test_the_loop_delay_in_lockstep_and_real_time_and_loss_as_a_hold():
    from ppc_formation_ros.core.feasibility import loop_delay, losses_in_a_row, realtime_delay_steps

    # lockstep: each hop rounded up to whole periods; loss costs time, not steps
    assert loop_delay(1000.0, 0.003).steps == 6 and loop_delay(100.0, 0.005, 0.001).steps == 2
    lossy = loop_delay(1000.0, 0.003, loss_pct=5.0, messages=10**6)
    assert lossy.steps == 6 and lossy.loss_steps == 0 and "costs time, not steps" in lossy.describe()
    # real time: a command answering step j arrives at t_j + L and is first used on step j + floor(L/dt)
    assert [realtime_delay_steps(L, 100.0) for L in (0.0, 0.00999, 0.010, 0.028)] == [0, 0, 1, 2]
    assert loop_delay(100.0, mode="realtime").steps == 0  # the 6 ms processing allowance alone
    # the longest run of losses expected at least once: M p^r >= 1
    assert losses_in_a_row(0.0, 10**6) == 0 and losses_in_a_row(1e-3, 100) == 1
    assert losses_in_a_row(2.0, 10010) == 2 and losses_in_a_row(5.0, 10010) == 3
    wifi = loop_delay(100.0, 0.005, 0.001, 2.0, "realtime", messages=10010)
    assert wifi.seconds == pytest.approx(0.012 + 0.006 + 2 * 0.005) and wifi.steps == 2 and wifi.loss_steps == 1
    for bad in (dict(loss_pct=100.0), dict(loss_pct=-1.0), dict(mode="async"), dict(delay_s=float("nan"))):
        with pytest.raises(ScenarioError):
            loop_delay(100.0, **bad)


@pytest.mark.parametrize("bound_steps", [0, 1, 2, 5])
def test_the_declared_delay_bound_puts_the_fastest_mode_at_its_kappa(pentagon, bound_steps):
    sc = pentagon.with_overrides(delay_bound_s=bound_steps / 1000.0)
    i, j = sc.formation.edge_index
    w = sc.gain_cap_scale * laws.edge_metropolis_weights(sc.formation)
    q = sc.formation.q_star
    sq = np.sum((q[i] - q[j]) ** 2, axis=1)
    kg = sc.k_ppc * laws.ppc_gain_cap(sq, sc.k_ppc, 1e-3, w)
    assert 1e-3 * _lambda_max(q, sc.formation.edges, kg) == pytest.approx(laws.delay_kappa(bound_steps), rel=1e-9)


def test_without_a_delay_the_report_has_no_delay_line_and_with_one_it_says_what_to_declare(pentagon):
    plain = analyze(pentagon, 1000.0, declared_bound=0.1)
    assert plain.delay.steps == 0 and plain.kappa_limit == 2.0 and plain.verdict == "feasible"
    assert not any("loop delay" in line for line in plain.lines())
    delayed = analyze(pentagon, 1000.0, declared_bound=0.1, delay_s=0.002)
    text = "\n".join(delayed.lines())
    assert delayed.verdict == "unstable" and "d = 4 steps" in text and "delay_bound_ms >= 4" in text
    assert "drift/5 periods" in text and delayed.edges[0].drift == pytest.approx(5 * plain.edges[0].drift)
    assert analyze(pentagon.with_overrides(delay_bound_s=0.004), 1000.0, declared_bound=0.1, delay_s=0.002).stable


def test_the_report_of_a_formation_past_a_hundred_agents_aligns_its_edge_rows():
    """Past n = 100 an edge such as (101,117) is 9 characters: the table raised "Sign not allowed
    in string format specifier", and so did the launcher, which prints it before every run."""
    from ppc_formation_ros.core.generate import GeneratorOptions, generate
    from ppc_formation_ros.core.scenario import scenario_from_text

    text, _, _ = generate(120, 2, seed=3, opt=GeneratorOptions(duration=0.05))
    lines = analyze(scenario_from_text(text)).lines()
    rows = [line for line in lines if line.startswith("  (")]
    assert len(rows) == 2 * 120 - 3  # minimally rigid in 2D
    ends = [tuple(map(int, r.strip()[1:r.strip().index(")")].split(","))) for r in rows]
    assert any(min(e) > 100 for e in ends)  # both ends past 100
    assert len({r.index(" m/s") for r in rows}) == 1  # one column, whatever the label's width


def test_a_bounded_table_keeps_every_edge_that_is_not_feasible_and_the_least_margins(pentagon):
    """lines(max_edges): what the launcher prints before a run (launcher/results.REPORT_EDGES; the
    whole report goes to DIR/feasibility.txt). Every edge that is not feasible is shown even past
    the bound; then the feasible edges of least width/drift, in edge order; one line counts the
    rest, with the least margin among them."""
    import re

    from ppc_formation_ros.core.generate import GeneratorOptions, generate
    from ppc_formation_ros.core.scenario import scenario_from_text

    def rows(lines):
        return [line for line in lines if line.startswith("  (")]

    text, _, _ = generate(40, 3, seed=2, opt=GeneratorOptions(duration=0.5))
    rep = analyze(scenario_from_text(text))
    assert len(rows(rep.lines())) == len(rep.edges) == 3 * 40 - 6 and rep.verdict == "feasible"
    short = rep.lines(max_edges=12)
    assert short[:3] == rep.lines()[:3] and rows(short) == [r for r in rows(rep.lines()) if r in short]
    shown = [e for e in rep.edges if any(line.startswith(f"  ({e.edge[0]},{e.edge[1]}) ") for line in rows(short))]
    left = [e for e in rep.edges if e not in shown]
    assert len(shown) == 12 and max(e.ratio for e in shown) <= min(e.ratio for e in left)
    least = float(re.search(r"width/drift >= ([0-9.e+]+)\)", short[-1])[1])
    assert short[-1].startswith(f"  ... and {len(rep.edges) - 12} more edges, all feasible")
    assert least == pytest.approx(min(e.ratio for e in left), rel=1e-2)
    assert rep.lines(max_edges=len(rep.edges)) == rep.lines()

    bad = analyze(pentagon.with_overrides(method="sampled", disturbance_scale=8.0))  # 1 infeasible, 3 marginal
    flagged = [e for e in bad.edges if e.verdict != "feasible"]
    assert len(flagged) >= 2 and any(e.verdict == "infeasible" for e in flagged)
    one = bad.lines(max_edges=1)
    assert len(rows(one)) == len(flagged) and all(e.verdict in " ".join(rows(one)) for e in flagged)
    assert one[-1].startswith(f"  ... and {len(bad.edges) - len(flagged)} more edges, all feasible")
