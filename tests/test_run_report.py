"""What the launcher says of a finished run, from its summary.json alone (launcher/run.py and
cli/run_formation.py): no ROS needed."""
from ppc_formation_ros.cli.run_formation import result_line
from ppc_formation_ros.launcher.results import bag_lacks

SUMMARY = dict(scenario="pentagon_realtime", controller="ppc", rate_hz=100.0, steps=12, wall_time_s=0.4,
               real_time_factor=0.3, final_shape_error=0.5, min_funnel_margin=0.01)


def test_the_result_line_of_a_real_time_run_that_no_command_answered_has_no_latency():
    """A real-time run stopped (Ctrl-C, --timeout) while the agents were still in their first
    Algorithm 1 has latency None in its summary: the line said a TypeError before."""
    line = result_line(dict(SUMMARY, latency_p50_ms=None, latency_p99_ms=None), "realtime")
    assert line.endswith("no latency (no command answered a measurement)"), line
    line = result_line(dict(SUMMARY, latency_p50_ms=1.25, latency_p99_ms=1.5), "realtime")
    assert line.endswith("latency p50 1.250 ms / p99 1.500 ms"), line
    assert "latency" not in result_line(SUMMARY, "lockstep")


def test_a_summary_whose_bag_lost_messages_fails_the_run_with_the_topics_named():
    """However the recorder ended: stopped by a signal, it writes its count but exits 0."""
    assert bag_lacks(dict(SUMMARY, bag_lost_messages={})) is None
    assert bag_lacks(SUMMARY) is None  # an unrecorded run
    line = bag_lacks(dict(SUMMARY, bag_lost_messages={"/agent_1/cmd_vel": 3, "/world/poses": 2}))
    assert line.startswith("the bag lacks 5 messages on 2 topics (/agent_1/cmd_vel 3, /world/poses 2)"), line


def test_a_run_with_a_leader_stopped_before_its_first_step_is_summarized(maneuver):
    """The launcher summarizes what the world did: a maneuver run stopped at step 0 (its leader
    killed there) has q(0) only, and still gets its summary, with no traceback in the launcher's
    thread."""
    import numpy as np

    from ppc_formation_ros.core.metrics import summarize
    from ppc_formation_ros.core.simulate import make_trajectory

    meta = dict(scenario="maneuver", controller="ppc", method="ros", rate_hz=1000.0, duration_s=0.0,
                n_agents=maneuver.n, dimension=maneuver.m, disturbance_scale=1.0, steps=0, wall_time_s=0.5)
    traj = make_trajectory(maneuver, np.zeros(1), np.asarray(maneuver.q0, dtype=float)[None], meta)
    assert traj.v_d.shape == traj.centroid_velocity.shape == (0, maneuver.m)
    s = summarize(traj)
    assert s["max_centroid_velocity_error"] is None and s["steps"] == 0
    assert np.isfinite(s["final_shape_error"])
