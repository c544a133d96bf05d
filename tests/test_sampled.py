"""The `sampled` (zero-order hold) method against the continuous ground truth."""
import numpy as np
import pytest

from ppc_formation_ros.core.simulate import plant_step, sample_time, simulate


def _sampled_vs_continuous(sc, rate):
    cont = simulate(sc.with_overrides(method="continuous", rate_hz=rate))
    samp = simulate(sc.with_overrides(method="sampled", rate_hz=rate))
    np.testing.assert_array_equal(samp.t, cont.t)
    return samp, cont, float(np.max(np.abs(samp.q - cont.q)))


def test_sampled_1khz_tracks_continuous_on_the_first_2s_of_the_pentagon(pentagon):
    """Tolerance, derived from dt: with a contracting closed loop, the zero-order hold delays
    each command by at most one period, so the sampled positions stay within the distance the
    fastest agent moves in one period, v_max dt (v_max from the continuous solution)."""
    sc = pentagon.with_overrides(duration=2.0, law="ppc_exact")
    rate = 1000.0
    samp, cont, err = _sampled_vs_continuous(sc, rate)
    v_max = np.max(np.abs(np.diff(cont.q, axis=0))) * rate
    tol = v_max / rate
    assert err <= tol, f"max |q_sampled - q_continuous| = {err:.3g} > v_max dt = {tol:.3g}"
    assert samp.t[0] == 0.0 and samp.t[-1] == 2.0 and len(samp.t) == 2001


def test_sampled_error_halves_when_the_rate_doubles(pentagon):
    """First-order convergence of the hold: err(dt) / err(dt/2) is close to 2."""
    sc = pentagon.with_overrides(duration=2.0, law="ppc_exact")
    errs = [_sampled_vs_continuous(sc, r)[2] for r in (500.0, 1000.0, 2000.0)]
    for coarse, fine in zip(errs, errs[1:]):
        assert 1.8 < coarse / fine < 2.2, errs


def test_plant_step_integrates_the_disturbance_exactly(pentagon):
    from scipy.integrate import quad

    dist = pentagon.scaled_disturbance()
    t0, t1 = 0.3, 0.3 + 1e-3
    moved = plant_step(np.zeros((5, 2)), t0, t1, np.zeros((5, 2)), dist)
    for a in range(5):
        for c in range(2):
            ref = quad(lambda t: dist.value(t)[a, c], t0, t1, epsabs=1e-16, epsrel=1e-13)[0]
            assert moved[a, c] == pytest.approx(ref, abs=1e-17)


def test_sample_times_are_exact_multiples(pentagon):
    assert [sample_time(k, 1000.0) for k in (0, 1, 2000)] == [0.0, 0.001, 2.0]
    samp = simulate(pentagon.with_overrides(method="sampled", duration=0.01, rate_hz=1000.0))
    np.testing.assert_array_equal(samp.t, np.arange(11) / 1000.0)


def test_sampled_maneuver_centroid_moves_by_dt_v_d(maneuver):
    samp = simulate(maneuver.with_overrides(method="sampled", duration=1.0))
    c = samp.q.mean(axis=1)
    step = np.diff(c, axis=0)
    expected = samp.v_d / 1000.0
    np.testing.assert_allclose(step, expected, atol=1e-12)


@pytest.mark.parametrize("steps, rate_hz, expected", [
    (3000, 1000.0, list(range(0, 3001, 10))),  # 100 Hz of sim time: every 10th step, 301 ticks
    (25, 100.0, list(range(26))),  # at 100 Hz, every step
    (1005, 1000.0, list(range(0, 1001, 10)) + [1005]),  # and always the last step
    (7, 250.0, [0, 3, 6, 7]),  # at most 100 Hz: every 3rd of 250 Hz (83 Hz)
    (4, 50.0, [0, 1, 2, 3, 4]),  # slower than 100 Hz: every step
])
def test_the_worlds_clock_ticks_are_counted_by_hand(steps, rate_hz, expected):
    """The /clock steps a launched run publishes (what the bag tests expect): written out here,
    not derived from the code that the world and those tests share."""
    from ppc_formation_ros.launcher.parameters import CLOCK_RATE_HZ, clock_steps

    assert CLOCK_RATE_HZ == 100.0
    assert clock_steps(steps, rate_hz) == expected
