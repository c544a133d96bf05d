"""The modelled channel delay through ROS: the world holds each measurement and
command for its delay; in lockstep the delays are whole steps drawn from the core's own seeded
arrays, so the offline `sampled` method with the same channel stays an exact oracle."""
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import CONFIG
from ppc_formation_ros.core.channel import Channel
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.launcher import run_formation

pytestmark = pytest.mark.ros


def test_lockstep_with_a_jittered_delay_equals_the_offline_method_with_the_same_channel(tmp_path):
    base = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=1.0, frame_seed=5)
    sc = base.with_overrides(channel=Channel(delay_s=0.003, jitter_s=0.001, seed=4))
    said = []
    res = run_formation(sc, "lockstep", tmp_path / "run", plots=False, report=said.append)
    assert res.exit_code == 0, "\n".join(said)
    z = np.load(Path(tmp_path / "run" / "trajectory.npz"))
    assert np.max(np.abs(z["q"] - simulate(sc).q)) <= 1e-9
    # and the delay is really applied: the undelayed run is far from it
    assert np.max(np.abs(z["q"] - simulate(base).q)) > 1e-3
    assert res.summary["channel_delay_ms"] == 3.0 and res.summary["channel_jitter_ms"] == 1.0


def test_a_lockstep_delay_that_is_not_whole_steps_is_refused_before_anything_starts(tmp_path):
    from ppc_formation_ros.core.errors import ScenarioError

    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", rate_hz=100.0, duration=1.0,
                                                                channel=Channel(delay_s=0.005))
    with pytest.raises(ScenarioError, match="whole number"):
        run_formation(sc, "lockstep", tmp_path / "run", plots=False)
    assert not (tmp_path / "run").exists()


def test_a_delay_the_analysis_rejects_is_flagged_before_the_run_which_reports_its_funnel_exits(tmp_path):
    """50 ms each way at 100 Hz (a loop delay of 10 periods): even with a declared bound that
    keeps the loop stable, no funnel absorbs the drift over 11 periods. The launcher says so
    before anything starts; the run then counts and reports the exits, and stays finite."""
    sc = load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(
        duration=5.0, channel=Channel(delay_s=0.05, seed=2), delay_bound_s=0.1)
    said = []
    res = run_formation(sc, "lockstep", tmp_path / "run", plots=False, report=said.append)
    assert res.exit_code == 0, "\n".join(said)
    started = next(i for i, m in enumerate(said) if m.startswith("started "))
    before = "\n".join(said[:started])
    assert "INFEASIBLE" in before and "d = 10 steps" in before, before
    s = res.summary
    assert s["funnel_exit_events"] > 0 and s["min_funnel_margin"] < 0
    assert any(m.startswith("funnel: ") and "exit events" in m for m in said[started:])
    z = np.load(tmp_path / "run" / "trajectory.npz")
    assert np.all(np.isfinite(z["q"])) and np.max(np.abs(z["q"])) < 100.0
    assert "non_finite" not in s["dropped_messages"]  # no agent ever sent a non-finite command


def test_a_realtime_delay_longer_than_a_period_still_delivers_and_records_the_last_step(tmp_path):
    """12 +- 1 ms each way at 100 Hz holds each measurement past the next tick, so the last one
    is still in the channel when the run's time ends. The world delivers it and waits for the
    answers: every agent answers the last step, the bag holds every measurement, command and
    edge view, and the run ends at once."""
    from ros_helpers import bag_metadata

    sc = load_scenario(CONFIG / "pentagon_wifi.yaml").with_overrides(
        duration=1.0, channel=Channel(delay_s=0.012, jitter_s=0.001, seed=1))
    said = []
    t0 = time.monotonic()
    res = run_formation(sc, "realtime", tmp_path / "run", plots=False, record=True, report=said.append)
    took = time.monotonic() - t0
    assert res.exit_code == 0, "\n".join(said)
    _, counts = bag_metadata(tmp_path / "run" / "bag")
    for i in range(1, sc.n + 1):  # consecutive delays differ by < a period: none is overtaken
        assert counts[f"/agent_{i}/neighbors"] == sc.steps, counts
        assert counts[f"/agent_{i}/edges"] == sc.steps, counts
        assert "answered the last step" in (tmp_path / "run" / "logs" / f"agent_{i}.log").read_text()
    assert "stopping without the last message" not in (tmp_path / "run" / "logs" / "recorder.log").read_text()
    latency = np.load(tmp_path / "run" / "world.npz")["latency_s"]
    # measured, and at least the measurement's own delay (12 - 1 ms): the answers came after the end
    assert np.all(np.isfinite(latency[sc.steps - 1])) and np.all(latency[sc.steps - 1] >= 0.011)
    # the run's time still ends with its last step, not after the answers' wait; loose, because
    # a real-time tick missed on this shared 2-core machine is lost time too
    assert res.summary["real_time_factor"] > 0.5
    assert took < 25, took


def test_a_last_step_answered_after_the_clocks_end_is_reported_as_answered(tmp_path, capfd):
    """The race of the test above: the agent's clock check may see the run's end before the
    delayed last measurement comes. The agent then already waits for its readers; once it answers
    the last step, its closing line says so, not that it missed it."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import PointCloud2

    from ppc_formation_msgs_py import qos, topics
    from ppc_formation_ros.launcher.environment import isolated_process_env
    from ppc_formation_ros.launcher.parameters import agent_parameters
    from ppc_formation_ros.nodes.agent import AgentNode

    sc = load_scenario(CONFIG / "pentagon.yaml")
    params = agent_parameters(sc, 1, sc.law, sc.dt, wait_for_feedforward=True)
    with isolated_process_env():
        ctx = Context()
        try:
            rclpy.init(context=ctx)
            agent = AgentNode(context=ctx, namespace="/agent_1",
                              parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
            reader = rclpy.create_node("edges_reader", namespace="/agent_1", context=ctx)
            reader.create_subscription(PointCloud2, topics.EDGES, lambda _m: None, qos.STATE)
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(agent)
            executor.add_node(reader)
            deadline = time.monotonic() + 10.0
            while agent.edges_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            assert agent.edges_pub.get_subscription_count() == 1
            agent._end("the run's clock reached its end")  # the clock check came first
            assert not agent.done.done()  # it waits for its reader
            agent._answered_last_step(sc.steps * sc.dt - sc.dt)  # then the delayed last measurement
            executor.remove_node(reader)
            reader.destroy_node()
            deadline = time.monotonic() + 10.0
            while not agent.done.done() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            assert agent.done.done() and agent.done.result() == 0
            executor.shutdown()
            agent.destroy_node()
        finally:
            ctx.try_shutdown()
    err = capfd.readouterr().err
    assert "done: answered the last step" in err and "after its clock had reached the run's end" in err, err
