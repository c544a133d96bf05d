"""The channel-delay model (core/channel.py), the offline `sampled` method under it, the aware
law's declared delay bound, and the delay predictions of the feasibility analysis against runs."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ppc_formation_ros.core import laws
from ppc_formation_ros.core.channel import Channel, ceil_steps, newest_arrived
from ppc_formation_ros.core.controller import AgentController, AgentSpec
from ppc_formation_ros.core.errors import ScenarioError
from ppc_formation_ros.core.feasibility import analyze
from ppc_formation_ros.core.metrics import summarize
from ppc_formation_ros.core.simulate import _sampled, _sampled_delayed, leader_term, plant_step, sample_time, simulate

from conftest import CONFIG


def _newest_arrived_brute_force(delays):
    k_max, n = delays.shape
    out = np.full((k_max, n), -1)
    for k in range(k_max):
        for i in range(n):
            arrived = [j for j in range(k + 1) if j + delays[j, i] <= k]
            out[k, i] = max(arrived) if arrived else -1
    return out


@settings(max_examples=100, deadline=None)
@given(hnp.arrays(np.int64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12),
                  elements=st.integers(0, 6)))
def test_newest_arrived_matches_a_brute_force_reference(delays):
    src = newest_arrived(delays)
    assert src.dtype == np.int64
    np.testing.assert_array_equal(src, _newest_arrived_brute_force(delays))


def test_newest_arrived_discards_a_message_older_than_one_delivered():
    # sample 0 takes 3 steps, sample 1 only 0: at step 1 sample 1 is the newest; sample 0,
    # arriving at step 3, is discarded (latest wins), so the source never goes back
    src = newest_arrived(np.array([[3], [0], [5], [5], [5], [5]]))
    assert src[:, 0].tolist() == [-1, 1, 1, 1, 1, 1]
    with pytest.raises(ValueError):
        newest_arrived(np.array([[-1]]))


def test_step_delays_are_seeded_whole_steps_in_the_jitter_window():
    ch = Channel(delay_s=0.003, jitter_s=0.002, seed=7)
    meas, cmd = ch.step_delays(1000.0, 400, 5)
    assert meas.shape == cmd.shape == (401, 5) and meas.dtype == cmd.dtype == np.int64
    assert meas.min() == 1 and meas.max() == 5 and cmd.min() == 1 and cmd.max() == 5  # 3 ± 2, every value drawn
    assert not np.array_equal(meas, cmd)  # two independent streams
    again = Channel(delay_s=0.003, jitter_s=0.002, seed=7).step_delays(1000.0, 400, 5)
    np.testing.assert_array_equal(meas, again[0]), np.testing.assert_array_equal(cmd, again[1])
    other = Channel(delay_s=0.003, jitter_s=0.002, seed=8).step_delays(1000.0, 400, 5)
    assert not np.array_equal(meas, other[0])
    # jitter larger than the delay: clipped at 0
    clipped, _ = Channel(delay_s=0.001, jitter_s=0.003, seed=1).step_delays(1000.0, 200, 3)
    assert clipped.min() == 0 and clipped.max() == 4 and np.mean(clipped == 0) > 0.3
    wall_m, wall_c = Channel(delay_s=0.005, jitter_s=0.001, seed=3).wall_delays(300, 4)
    assert wall_m.shape == (301, 4) and 0.004 <= wall_m.min() < 0.0042 and 0.0058 < wall_m.max() <= 0.006
    assert not np.array_equal(wall_m, wall_c)
    zero_m, zero_c = Channel().step_delays(100.0, 10, 2)
    assert Channel().zero and not zero_m.any() and not zero_c.any()


@pytest.mark.parametrize("kwargs,rate,message", [
    (dict(delay_s=0.0035), 1000.0, "channel.delay_ms: 3.5 is not a whole number of 1 ms steps at 1000 Hz"),
    (dict(jitter_s=0.005), 300.0, "channel.jitter_ms: 5 is not a whole number of 3.33333 ms steps at 300 Hz"),
])
def test_a_delay_that_is_not_whole_steps_is_refused(kwargs, rate, message):
    with pytest.raises(ScenarioError) as err:
        Channel(**kwargs).step_delays(rate, 10, 2)
    assert str(err.value) == message


@pytest.mark.parametrize("kwargs,field", [(dict(delay_s=-0.001), "channel.delay_ms"),
                                          (dict(jitter_s=math.nan), "channel.jitter_ms"),
                                          (dict(delay_s=math.inf), "channel.delay_ms"),
                                          (dict(seed=-1), "channel.seed"), (dict(seed=1.5), "channel.seed")])
def test_a_bad_channel_is_one_scenario_error_line(kwargs, field):
    with pytest.raises(ScenarioError) as err:
        Channel(**kwargs)
    assert err.value.field == field and "\n" not in str(err.value)


def test_ceil_steps_rounds_a_bound_up_to_whole_periods():
    assert ceil_steps(0.0, 100.0) == 0 and ceil_steps(0.02, 100.0) == 2 and ceil_steps(0.021, 100.0) == 3
    assert ceil_steps(0.003, 1000.0) == 3  # 3.0000000000000004 periods is 3


@pytest.mark.parametrize("d", range(0, 9))
def test_delay_gain_limit_is_where_the_roots_of_the_delayed_loop_leave_the_unit_circle(d):
    """x_{k+1} = x_k - kappa x_{k-d}: characteristic polynomial z^(d+1) - z^d + kappa."""
    def radius(kappa):
        return np.abs(np.roots([1.0, -1.0] + [0.0] * (d - 1) + [kappa] if d else [1.0, kappa - 1.0])).max()

    limit = laws.delay_gain_limit(d)
    assert radius(limit * (1 - 1e-6)) < 1 < radius(limit * (1 + 1e-6))
    assert all(radius(kappa) < 1 for kappa in np.linspace(1e-3, limit * 0.999, 50))
    assert laws.delay_kappa(d) == pytest.approx(0.75 * limit)
    # 0.75 of it also meets the 3/2-type condition for a delay varying in [0, d]
    assert laws.delay_kappa(d) * (d + 1) < 1.5 + 1.0 / (2 * (d + 1))
    if d == 0:
        assert limit == 2.0 and laws.delay_kappa(0) == laws.KAPPA == 1.5
    if d == 1:
        assert limit == pytest.approx(1.0)


def test_the_capped_law_converges_under_random_time_varying_delays_up_to_its_bound():
    rng = np.random.default_rng(0)
    for d in (1, 2, 4):
        kappa, x = laws.delay_kappa(d), [1.0] * (d + 1)
        for k in range(3000):
            x.append(x[-1] - kappa * x[-1 - rng.integers(0, d + 1)])
        assert abs(x[-1]) < 1e-6


# ------------------------------------------------------------------------------- the scenario

def _pentagon_data(**sections):
    import yaml

    data = yaml.safe_load((CONFIG / "pentagon.yaml").read_text())
    for key, value in sections.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return data


def test_the_channel_section_and_the_delay_bound_load_and_override(pentagon):
    from ppc_formation_ros.core.scenario import scenario_from_dict

    assert pentagon.channel == Channel() and pentagon.channel.zero and pentagon.delay_bound_s == 0.0
    sc = scenario_from_dict(_pentagon_data(channel={"delay_ms": 3, "jitter_ms": 1, "seed": 9},
                                           performance={"delay_bound_ms": 8}))
    assert sc.channel == Channel(delay_s=0.003, jitter_s=0.001, seed=9) and not sc.channel.zero
    assert sc.delay_bound_s == 0.008 and sc.delay_bound_steps == 8  # at 1 kHz
    # the cap puts the fastest mode at delay_kappa(8) instead of KAPPA: c scales with it
    assert sc.gain_cap_scale == pytest.approx(pentagon.gain_cap_scale * laws.delay_kappa(8) / laws.KAPPA)
    assert AgentSpec.from_scenario(sc, 1).gain_cap_scale == sc.gain_cap_scale  # what the agent is given
    slow = sc.with_overrides(rate_hz=100.0)
    assert slow.delay_bound_steps == 1 and slow.gain_cap_scale == pytest.approx(
        pentagon.gain_cap_scale * laws.delay_kappa(1) / laws.KAPPA)
    other = sc.with_overrides(channel=Channel(delay_s=0.002), delay_bound_s=0.0)
    assert other.channel.delay_s == 0.002 and other.gain_cap_scale == pytest.approx(pentagon.gain_cap_scale)


@pytest.mark.parametrize("sections,field,problem", [
    (dict(channel={"delay_ms": -1}), "channel.delay_ms", "must be >= 0"),
    (dict(channel={"jitter_ms": "a"}), "channel.jitter_ms", "must be a number"),
    (dict(channel={"seed": -2}), "channel.seed", "non-negative integer"),
    (dict(channel={"delay": 3}), "channel", "unknown key"),
    (dict(channel=[3]), "channel", "must be a mapping"),
    (dict(performance={"delay_bound_ms": -5}), "performance.delay_bound_ms", "must be >= 0"),
])
def test_a_bad_channel_section_is_one_line_naming_the_field(sections, field, problem):
    from ppc_formation_ros.core.scenario import scenario_from_dict

    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(_pentagon_data(**sections))
    assert err.value.field == field and problem in err.value.problem and "\n" not in str(err.value)


def test_a_real_time_delay_need_not_be_whole_steps_but_a_sampled_run_does(pentagon):
    sc = pentagon.with_overrides(channel=Channel(delay_s=0.0025), method="sampled", duration=0.01)  # loads: real time
    with pytest.raises(ScenarioError) as err:
        simulate(sc)
    assert str(err.value) == "channel.delay_ms: 2.5 is not a whole number of 1 ms steps at 1000 Hz"


# ------------------------------------------------------------------------------ the offline method

@pytest.fixture(scope="module")
def fast_pentagon():
    """The 100 Hz pentagon, sampled, 1 s: 100 steps."""
    from ppc_formation_ros.core.scenario import load_scenario

    return load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(method="sampled", duration=1.0)


@pytest.mark.parametrize("law", ["ppc", "robust_conventional"])
def test_a_zero_channel_is_todays_sampled_method_and_its_delayed_path_agrees(fast_pentagon, law):
    sc = fast_pentagon.with_overrides(law=law)
    today = _sampled(sc)
    assert np.array_equal(simulate(sc).q, today.q)  # the zero channel takes today's path, bit for bit
    np.testing.assert_allclose(_sampled_delayed(sc).q, today.q, rtol=0, atol=1e-13)


def _agents_reference(sc):
    """An independent loop over the agents' own controllers (AgentController's float path), one
    agent at a time, with the channel's delays: the semantics of docs/conventions.md."""
    n, m, n_steps = sc.n, sc.m, sc.steps
    meas, cmd = sc.channel.step_delays(sc.rate_hz, n_steps, n)
    src_m, src_c = newest_arrived(meas), newest_arrived(cmd)
    agents = [AgentController(AgentSpec.from_scenario(sc, i + 1)) for i in range(n)]
    dist = sc.scaled_disturbance()
    q, u = [sc.q0.copy()], []
    for k in range(n_steps):
        t = sample_time(k, sc.rate_hz)
        u_k = np.zeros((n, m))
        for i, agent in enumerate(agents):
            seen = q[max(src_m[k, i], 0)]  # before anything arrived: the robots at rest at q(0)
            nb = np.array(agent.spec.neighbors) - 1
            u_k[i] = agent.command(t, seen[nb] - seen[i])[0]
        u.append(u_k + leader_term(sc, t))
        applied = np.array([u[src_c[k, i]][i] if src_c[k, i] >= 0 else np.zeros(m) for i in range(n)])
        q.append(plant_step(q[k], t, sample_time(k + 1, sc.rate_hz), applied, dist))
    return np.array(q)


@pytest.mark.parametrize("law,channel", [("ppc", Channel(delay_s=0.02, jitter_s=0.01, seed=3)),
                                         ("ppc_exact", Channel(delay_s=0.01, jitter_s=0.01, seed=4)),
                                         ("robust_conventional", Channel(delay_s=0.01, jitter_s=0.02, seed=5))])
def test_the_delayed_method_equals_the_agents_own_loop(fast_pentagon, law, channel):
    sc = fast_pentagon.with_overrides(law=law, channel=channel, delay_bound_s=0.06)
    ours = simulate(sc).q
    ref = _agents_reference(sc)
    assert np.abs(ref - sc.q0).max() > 0.05  # it moved
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)


def test_the_leader_agent_adds_its_feedforward_to_the_delayed_command(maneuver):
    sc = maneuver.with_overrides(method="sampled", rate_hz=200.0, duration=0.5,
                                 channel=Channel(delay_s=0.005, jitter_s=0.005, seed=2), delay_bound_s=0.02)
    np.testing.assert_allclose(simulate(sc).q, _agents_reference(sc), rtol=0, atol=1e-12)


def test_the_continuous_method_refuses_a_channel(fast_pentagon):
    with pytest.raises(ScenarioError) as err:
        simulate(fast_pentagon.with_overrides(method="continuous", channel=Channel(delay_s=0.01)))
    assert err.value.field == "channel" and "\n" not in str(err.value)


# ---------------------------------------------------- predictions against runs (pentagon, 200 Hz)

@pytest.fixture(scope="module")
def pentagon_200():
    """pentagon_realtime at 200 Hz, a quarter of the paper's disturbance, 6 s, 5 ms each way
    (2 steps of loop delay)."""
    from ppc_formation_ros.core.scenario import load_scenario

    return load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(
        method="sampled", rate_hz=200.0, disturbance_scale=0.25, duration=6.0, channel=Channel(delay_s=0.005, seed=1))


def _first_exit(traj):
    margins = np.nan_to_num(np.minimum(traj.e - traj.e_lower, traj.e_upper - traj.e), nan=-1.0)
    return traj.t[np.argmax(np.any(margins <= 0, axis=1))]


def test_a_delay_the_d0_law_cannot_take_is_predicted_unstable_and_diverges(pentagon_200):
    """kappa = 1.5 is beyond the 2-step limit 2 sin(pi/10) = 0.62."""
    rep = analyze(pentagon_200)
    assert rep.delay.steps == 2 and rep.kappa_limit == pytest.approx(2 * math.sin(math.pi / 10))
    assert rep.verdict == "unstable" and not rep.ok and rep.kappa == pytest.approx(1.5)
    assert "needs performance.delay_bound_ms >= 10" in "\n".join(rep.lines())
    with np.errstate(all="ignore"):
        traj = simulate(pentagon_200)
    s = summarize(traj)
    assert s["funnel_exit_events"] > 0 and not s["final_shape_error"] < 1.0  # it diverged
    assert rep.unstable_from < _first_exit(traj)  # after the loop went unstable, not before


def test_the_same_delay_with_a_declared_bound_holds_the_funnel_as_predicted(pentagon_200):
    bounded = pentagon_200.with_overrides(delay_bound_s=0.010)  # 2 steps at 200 Hz
    rep = analyze(bounded)
    assert rep.delay_bound_steps == 2 and rep.stable and rep.verdict == "feasible", rep.lines()
    assert rep.kappa <= laws.delay_kappa(2) * (1 + 1e-12)
    s = summarize(simulate(bounded))
    assert s["final_shape_error"] < 0.02 and s["min_funnel_margin"] > 0 and s["funnel_exit_events"] == 0


def test_a_large_delay_is_flagged_and_the_run_reports_exits_with_finite_commands(fast_pentagon):
    """50 ms each way at 100 Hz (d = 10), with a bound the law honours: the funnel cannot hold."""
    sc = fast_pentagon.with_overrides(duration=5.0, channel=Channel(delay_s=0.05, seed=2), delay_bound_s=0.1)
    rep = analyze(sc)
    assert rep.delay.steps == 10 and rep.stable and rep.verdict == "infeasible" and not rep.ok
    traj = simulate(sc)
    s = summarize(traj)
    assert s["funnel_exit_events"] > 0 and np.all(np.isfinite(traj.q)) and np.abs(np.diff(traj.q, axis=0)).max() < 0.5


# ------------------------------------------------------------------------------------ check.py

def _check(*args):
    import subprocess
    import sys

    from conftest import ROOT

    return subprocess.run([sys.executable, str(ROOT / "scripts" / "check.py"), str(CONFIG / "pentagon_realtime.yaml"),
                           *args], capture_output=True, text=True, timeout=120)


def test_check_flags_a_50_ms_delay_at_100_hz_and_exits_1():
    r = _check("--rate", "100", "--delay-ms", "50", "--jitter-ms", "0")
    assert r.returncode == 1 and r.stderr == "", r.stdout + r.stderr
    assert "INFEASIBLE" in r.stdout and "d = 10 steps" in r.stdout and "drift/11 periods" in r.stdout
    assert "needs performance.delay_bound_ms >= 100" in r.stdout


def test_check_bad_delay_input_is_one_line_and_exit_2():
    r = _check("--rate", "100", "--loss-pct", "100")
    assert r.returncode == 2 and r.stdout == "" and r.stderr.strip().splitlines() == [
        "error: --loss-pct: must be a percentage in [0, 100), got 100"]


def test_check_passes_the_declared_bound_and_the_realtime_mode(capsys):
    import importlib.util

    from conftest import ROOT

    spec = importlib.util.spec_from_file_location("check_script", ROOT / "scripts" / "check.py")
    check = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(check)
    cfg = str(CONFIG / "pentagon_realtime.yaml")
    common = ["--rate", "200", "--disturbance-scale", "0.25", "--delay-ms", "5"]
    assert check.main([cfg, *common, "--delay-bound-ms", "10"]) == 0
    said = capsys.readouterr().out
    assert "FEASIBLE" in said and "INFEASIBLE" not in said and "UNSTABLE" not in said
    # real time: L = 2 x 5 + 6 ms = 16 ms -> 3 steps at 200 Hz, beyond a 2-step bound
    assert check.main([cfg, *common, "--delay-bound-ms", "10", "--mode", "realtime"]) == 1
    assert "d = floor(L / dt) = 3 steps" in capsys.readouterr().out
    with pytest.raises(ScenarioError, match="--delay-ms: the delay, loss and mode options need --rate HZ"):
        check.main([cfg, "--delay-ms", "3"])
