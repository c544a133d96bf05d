import numpy as np
import pytest
from scipy.integrate import quad

from ppc_formation_ros.core.disturbance import parse_profile
from ppc_formation_ros.core.errors import ScenarioError


def test_pentagon_disturbance_is_the_papers(pentagon):
    d = pentagon.disturbance
    for t in (0.0, 0.37, 1.9, 12.3):
        pi = np.pi
        expect = np.zeros((5, 2))
        expect[1] = [0.6 * np.sin(1.2 * pi * t) - 0.3 * np.sin(0.6 * pi * t), 0.5 * np.sin(pi * t)]
        expect[2] = [0.3 * np.sin(0.6 * pi * t) - 0.6 * np.sin(1.2 * pi * t), -0.5 * np.sin(pi * t)]
        np.testing.assert_allclose(d.value(t), expect, atol=1e-15)
        np.testing.assert_allclose(d.scaled(4.0).value(t), 4 * expect, atol=1e-15)


def test_tetrahedron_disturbance_is_the_papers(tetrahedron):
    t, pi = 0.77, np.pi
    s, c = np.sin, np.cos
    expect = np.array([
        [0.4 * s(0.8 * pi * t) + 0.25 * c(2 * pi * t), 0.5 * c(pi * t), 0.4 * s(2 * pi * t) + 0.2 * c(1.2 * pi * t)],
        [0.8 * s(1.2 * pi * t) + 0.3 * c(0.5 * pi * t), 0.4 * s(0.8 * pi * t) + 0.25 * c(2 * pi * t),
         0.35 * s(0.6 * pi * t) + 0.6 * c(1.2 * pi * t)],
        [0.2 * s(1.2 * pi * t) + 0.4 * c(0.5 * pi * t), 0.2 * s(1.2 * pi * t), 0.5 * s(1.5 * pi * t) + 0.4 * c(2 * pi * t)],
        [0.35 * s(0.6 * pi * t) + 0.6 * c(1.2 * pi * t), 0.4 * s(0.8 * pi * t) + 0.25 * c(2 * pi * t),
         0.5 * s(0.8 * pi * t) + 0.7 * c(pi * t)]])
    np.testing.assert_allclose(tetrahedron.disturbance.value(t), expect, atol=1e-15)


def test_leader_velocity_is_the_papers(maneuver):
    for t in (0.0, 1.0, 7.7):
        np.testing.assert_allclose(maneuver.v_d.value(t), [np.sin(0.5 * t), np.cos(0.5 * t)], atol=1e-15)


def test_constant_and_random_components_and_exact_integrals():
    comps = [{"type": "constant", "agent": 1, "value": [0.1, -0.2]},
             {"type": "random", "agents": [2], "rms": 0.3, "bandwidth_hz": 2.0, "components": 24, "seed": 5},
             {"type": "sinusoid", "agent": 2, "axis": "y", "wave": "cos", "amplitude": 0.4, "omega": 3.0, "phase": 0.2}]
    p = parse_profile(comps, n=2, m=2, path="disturbance.components")
    again = parse_profile(comps, n=2, m=2, path="disturbance.components")
    np.testing.assert_array_equal(p.value(1.3), again.value(1.3))  # seeded: reproducible
    np.testing.assert_allclose(p.value(5.0)[0], [0.1, -0.2])
    ts = np.linspace(0, 200, 40001)
    rms = np.sqrt(np.mean([p.value(t)[1, 0] ** 2 for t in ts]))
    assert 0.2 < rms < 0.4  # about the requested 0.3
    for t0, t1 in ((0.0, 0.001), (3.2, 4.9)):
        for a in range(2):
            for c in range(2):
                ref = quad(lambda t: p.value(t)[a, c], t0, t1, epsabs=1e-15, limit=200)[0]
                assert p.integral(t0, t1)[a, c] == pytest.approx(ref, abs=1e-13)
    assert np.all(p.amplitude_bound() >= np.abs(p.value(2.2)))


@pytest.mark.parametrize("comp,field", [
    ({"type": "sinusoid", "agent": 9, "axis": "x", "amplitude": 1, "omega": 1}, "agent"),
    ({"type": "sinusoid", "agent": 1, "axis": "z", "amplitude": 1, "omega": 1}, "axis"),
    ({"type": "sinusoid", "agent": 1, "axis": "x", "amplitude": float("nan"), "omega": 1}, "amplitude"),
    ({"type": "sinusoid", "agent": 1, "axis": "x", "amplitude": 1, "omega": 1, "omega_pi": 1}, "exactly one"),
    ({"type": "sinusoid", "agent": 1, "axis": "x", "amplitude": "0.6*sin(t)", "omega": 1}, "amplitude"),
    ({"type": "random", "agents": [1], "rms": 1, "bandwidth_hz": 1}, "seed"),
    ({"type": "gaussian"}, "type"),
])
def test_bad_components_name_the_field(comp, field):
    with pytest.raises(ScenarioError, match=field):
        parse_profile([comp], n=2, m=2, path="disturbance.components")


@pytest.mark.parametrize("chunk", [1, 7, 1000])
def test_period_integrals_equal_one_integral_per_period(chunk):
    """The world and the offline sampled method take each period's disturbance integral from
    PeriodIntegrals (a chunk of periods per numpy evaluation): it must give `integral`'s
    numbers, in any order of access and across chunk boundaries."""
    from ppc_formation_ros.core.simulate import PeriodIntegrals, sample_time

    comps = [{"type": "constant", "agent": 1, "value": [0.1, -0.2, 0.05]},
             {"type": "random", "agents": [2, 3], "rms": 0.3, "bandwidth_hz": 5.0, "components": 12, "seed": 1},
             {"type": "sinusoid", "agent": 3, "axis": "z", "wave": "cos", "amplitude": 0.4, "omega": 3.0, "phase": 0.2}]
    p = parse_profile(comps, n=3, m=3, path="disturbance.components")
    t = np.array([sample_time(k, 250.0) for k in range(60)])
    table = PeriodIntegrals(p, t, chunk=chunk)
    order = list(range(59)) + list(range(58, -1, -3)) + [30, 0, 58]
    for k in order:
        got, want = table[k], p.integral(t[k], t[k + 1])
        assert got.shape == (3, 3)
        np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-18)
    zero = PeriodIntegrals(parse_profile(None, n=2, m=2, path="d"), t)
    assert np.array_equal(zero[5], np.zeros((2, 2)))
