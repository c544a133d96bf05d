"""The formation generator (core/generate.py, scripts/make_formation.py): property tests."""
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import ROOT
from ppc_formation_ros.core import funnel as fn
from ppc_formation_ros.core.formation import expected_rank, pairwise_distances, rigidity_report
from ppc_formation_ros.core.generate import RIGIDITY_MARGIN, GeneratorOptions, generate
from ppc_formation_ros.core.scenario import load_scenario

PROPS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def replay(m, moves):
    """The edge set that the recorded moves build from the simplex, move by move."""
    edges = {(i, j) for i in range(1, m + 2) for j in range(i + 1, m + 2)}
    for mv in moves:
        assert mv.agent == m + 2 + moves.index(mv)
        if mv.kind == "split":
            assert mv.removed in edges and set(mv.removed) <= set(mv.neighbors)
            edges.remove(mv.removed)
            assert len(mv.neighbors) == m + 1
        else:
            assert mv.kind == "vertex" and len(mv.neighbors) == m
        edges |= {(u, mv.agent) for u in mv.neighbors}
    return edges


def check_generated(n, m, seed, opt=GeneratorOptions()):
    text, sc, g = generate(n, m, seed, opt)
    f = sc.formation
    # the graph: mn - m(m+1)/2 edges, exactly those the Henneberg moves made
    assert f.l == m * n - m * (m + 1) // 2 == expected_rank(n, m)
    assert set(f.edges) == replay(m, g.moves) and len(set(f.edges)) == f.l
    # rigid, and q* infinitesimally rigid with the stated margin
    rep = rigidity_report(f.q_star, f.edges)
    assert rep.minimally_and_infinitesimally_rigid
    assert rep.margin >= RIGIDITY_MARGIN * opt.edge_max
    # the radii with the mu margins, on every edge; no pair of targets closer than edge_min
    r_sij, r_cij = sc.edge_radii()
    assert np.all(f.d - r_sij >= sc.performance.mu_lower) and np.all(r_cij - f.d >= sc.performance.mu_upper)
    assert np.all((f.d >= opt.edge_min - 1e-5) & (f.d <= opt.edge_max + 1e-5))
    assert pairwise_distances(f.q_star)[np.triu_indices(n, 1)].min() >= opt.edge_min - 1e-5
    # q(0): within the perturbation of q*, and Algorithm 1 admits it
    assert np.all(np.linalg.norm(sc.q0 - f.q_star, axis=1) <= opt.perturbation + 1e-5)
    i, j = f.edge_index
    e0 = np.linalg.norm(sc.q0[i] - sc.q0[j], axis=1) - f.d
    fun = fn.funnel_from_initial_errors(e0, f.d, r_sij, r_cij, sc.performance)
    assert np.all((-fun.e_lo0 < e0) & (e0 < fun.e_up0))
    assert rigidity_report(sc.q0, f.edges).infinitesimally_rigid
    # some agents are disturbed, not all
    disturbed = {int(k) // m for k in sc.disturbance.index}
    assert 1 <= len(disturbed) <= max(1, round(opt.disturbed_share * n))
    return text, g


@PROPS
@given(n=st.integers(3, 40), m=st.sampled_from([2, 3]), seed=st.integers(0, 2**32 - 1))
def test_generated_scenarios_hold_every_property(n, m, seed):
    n = max(n, m + 1)
    text, _ = check_generated(n, m, seed)
    assert generate(n, m, seed)[0] == text  # deterministic


@PROPS
@given(m=st.sampled_from([2, 3]), seed=st.integers(0, 2**32 - 1), pert=st.floats(0.0, 0.4),
       split=st.floats(0.0, 1.0))
def test_options_are_respected(m, seed, pert, split):
    check_generated(12, m, seed, GeneratorOptions(perturbation=pert, split_share=split))


def test_edge_splits_occur_and_not_every_graph_is_a_trilateration():
    splits = [generate(12, m, seed)[2].n_splits for m in (2, 3) for seed in range(10)]
    assert sum(s > 0 for s in splits) >= 15, splits
    # with split_share 0 every move is a vertex addition
    assert all(generate(12, m, seed, GeneratorOptions(split_share=0.0))[2].n_splits == 0
               for m in (2, 3) for seed in range(3))


@pytest.mark.parametrize("m", [2, 3])
def test_two_hundred_agents(m):
    check_generated(200, m, seed=11)


def test_seeds_differ():
    assert generate(10, 2, 1)[0] != generate(10, 2, 2)[0]


def run(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "make_formation.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=60)


def test_front_end_round_trip_is_byte_identical(tmp_path):
    a, b = tmp_path / "a.yaml", tmp_path / "sub" / "b.yaml"
    r = run("--agents", 9, "--dimension", 3, "--seed", 5, "--perturbation", 0.2, "--out", a)
    assert r.returncode == 0, r.stderr
    assert run("--seed", 5, "--dimension", 3, "--perturbation", 0.2, "--agents", 9, "--out", b).returncode == 0
    assert a.read_bytes() == b.read_bytes()
    stdout = run("--agents", 9, "--dimension", 3, "--seed", 5, "--perturbation", 0.2).stdout
    assert stdout == a.read_text()
    sc = load_scenario(a)
    text, ref, _ = generate(9, 3, 5, GeneratorOptions(perturbation=0.2))
    assert np.array_equal(sc.formation.q_star, ref.formation.q_star) and sc.formation.edges == ref.formation.edges
    assert np.array_equal(sc.q0, ref.q0) and sc.n == 9 and sc.m == 3


@pytest.mark.parametrize("args, field", [
    (["--agents", 3, "--dimension", 3, "--seed", 1], "--agents"),
    (["--agents", 5, "--dimension", 4, "--seed", 1], "--dimension"),
    (["--agents", "five", "--dimension", 2, "--seed", 1], "--agents"),
    (["--agents", 5, "--dimension", 2], "--seed"),
    (["--agents", 5, "--dimension", 2, "--seed", -1], "--seed"),
    (["--agents", 5, "--dimension", 2, "--seed", 1, "--perturbation", 20.0], "--perturbation"),
    (["--agents", 5, "--dimension", 2, "--seed", 1, "--perturbation", "nan"], "--perturbation"),
    (["--agents", 5, "--dimension", 2, "--seed", 1, "--edge-length", 0.2, 2.0], "--edge-length"),
    (["--agents", 5, "--dimension", 2, "--seed", 1, "--split-share", 1.5], "--split-share"),
    (["--agents", 5, "--dimension", 2, "--seed", 1, "--sensing-radius", "nan"], "--sensing-radius"),
    (["--agents", 5, "--dimension", 2, "--seed", 1, "--duration", -1], "simulation.duration"),
])
def test_bad_arguments_exit_2_with_one_line(args, field, tmp_path):
    out = tmp_path / "x.yaml"
    r = run(*args, "--out", out)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and field in lines[0], r.stderr
    assert "Traceback" not in r.stderr and not out.exists()
