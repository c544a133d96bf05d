"""Robots that are not points, through ROS (docs/robots.md "Through ROS"): unicycles in lockstep
and real time, their bags, frame invariance, saturation and the drivers' limits, and the MuJoCo
plant against its offline twin. Every run is the real multi-process system."""
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from conftest import CONFIG, ROOT
from ppc_formation_ros.core.metrics import summarize
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.launcher import run_formation
from ppc_formation_ros.plants import make_plant
from ros_helpers import bag_payloads, replay_into_fresh_agents, run_in_thread, run_processes, started_at, wait_for

pytestmark = pytest.mark.ros

STEPS = 500  # 0.5 s at 1 kHz
HEADING = 1e-9  # rad


def scenario_file(path, config: str, edit) -> str:
    """A copy of config/CONFIG at `path`, changed by edit(data) (the YAML as a dict)."""
    data = yaml.safe_load((CONFIG / config).read_text())
    edit(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(path)


def run(sc, mode, out, **kw):
    res = run_formation(sc, mode, out, plots=False, report=lambda m: None, **kw)
    assert res.exit_code == 0, "\n".join(res.messages)
    return res.summary, np.load(out / "trajectory.npz")


def offline(sc):
    return simulate(sc, make_plant(sc))


def assert_equal_runs(z, off, what: str) -> None:
    assert z["q"].shape == off.q.shape, what
    err = np.max(np.abs(z["q"] - off.q))
    assert err <= 1e-9, f"{what}: max |q_ros - q_offline| = {err:.3g}"
    if off.heading is not None:
        assert np.max(np.abs(z["heading"] - off.heading)) <= HEADING, what


@pytest.fixture(scope="module")
def unicycles(tmp_path_factory):
    """The recorded lockstep unicycle pentagon (§6.2's q*, seeded headings), and its offline twin."""
    sc = load_scenario(CONFIG / "pentagon_unicycle.yaml").with_overrides(method="sampled", duration=STEPS / 1000.0)
    out = tmp_path_factory.mktemp("unicycles")
    summary, z = run(sc, "lockstep", out, record=True)
    return sc, out, summary, z, offline(sc)


def test_a_lockstep_unicycle_run_equals_the_offline_sampled_method(unicycles):
    sc, _, s, z, off = unicycles
    assert_equal_runs(z, off, "unicycles")
    assert s["robot"] == "unicycle" and s["projection_distance"] == sc.robot.projection_distance
    assert s["saturated_steps"] == [0] * sc.n and s["over_limit_commands"] == [0] * sc.n
    assert s["min_funnel_margin"] > 0 and s["bag_lost_messages"] == {}


def _disturbance_integral(sc, components, t0: float, t1: float) -> np.ndarray:
    """int_t0^t1 delta(t) dt (n, 2) of the scenario's sinusoids (its YAML's), worked out here."""
    out = np.zeros((sc.n, 2))
    for c in components:
        w = c["omega_pi"] * math.pi
        f = (lambda t: -math.cos(w * t) / w) if c["wave"] == "sin" else (lambda t: math.sin(w * t) / w)
        out[c["agent"] - 1, "xy".index(c["axis"])] += sc.disturbance_scale * c["amplitude"] * (f(t1) - f(t0))
    return out


def test_every_recorded_command_is_a_unicycle_twist_that_integrates_to_the_recorded_poses(unicycles):
    """rosbags decodes the bag: linear.x = v and angular.z = omega only, and the arcs of those
    commands (plus the disturbance's integral) carry each recorded pose to the next, to 1e-9."""
    from rosbags.highlevel import AnyReader

    sc, out, _, _, _ = unicycles
    h = 1.0 / sc.rate_hz
    vw = np.full((STEPS, sc.n, 2), np.nan)
    pose = np.full((STEPS + 1, sc.n, 3), np.nan)
    with AnyReader([out / "bag"]) as r:
        conns = [c for c in r.connections if c.topic == "/world/poses" or c.topic.endswith("/cmd_vel")]
        for conn, _, raw in r.messages(connections=conns):
            msg = r.deserialize(raw, conn.msgtype)
            k = round((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9) * sc.rate_hz)
            if conn.topic == "/world/poses":
                pose[k] = [(p.position.x, p.position.y, 2.0 * math.atan2(p.orientation.z, p.orientation.w))
                           for p in msg.poses]
                continue
            tw = msg.twist
            assert (tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y) == (0.0,) * 4, conn.topic
            vw[k, int(conn.topic.split("/")[1].split("_")[1]) - 1] = (tw.linear.x, tw.angular.z)
    assert not np.isnan(vw).any() and not np.isnan(pose).any()
    components = yaml.safe_load(open(sc.source))["disturbance"]["components"]
    x = pose[0].copy()
    for k in range(STEPS):
        v, w = vw[k, :, 0], vw[k, :, 1]
        chord = np.where(w == 0, v * h, 2.0 * v * np.sin(0.5 * w * h) / np.where(w == 0, 1.0, w))
        mid = x[:, 2] + 0.5 * w * h
        x[:, 0] += chord * np.cos(mid)
        x[:, 1] += chord * np.sin(mid)
        x[:, 2] += w * h
        x[:, :2] += _disturbance_integral(sc, components, k * h, (k + 1) * h)
        assert np.max(np.abs(x[:, :2] - pose[k + 1, :, :2])) <= 1e-9, k
        assert np.max(np.abs(np.angle(np.exp(1j * (x[:, 2] - pose[k + 1, :, 2]))))) <= HEADING, k


def tool(name: str, *args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / name), *map(str, args)], capture_output=True,
                          text=True, timeout=300)


def from_bag(run_dir, tmp_path, live: dict, replay: bool = False) -> dict:
    """plot_run.py and animate_run.py on a run's bag alone (and replay_bag.py): the summary it
    rebuilds, whose figures are the live run's."""
    r = tool("plot_run.py", run_dir, "--out", tmp_path / "p")
    assert r.returncode == 0, r.stderr
    again = json.loads((tmp_path / "p" / "summary.json").read_text())
    for key in ("final_shape_error", "min_funnel_margin"):
        assert abs(again[key] - live[key]) <= 1e-9, key
    r = tool("animate_run.py", run_dir, "--frames", 3, "--out", tmp_path / "a.gif")
    assert r.returncode == 0 and (tmp_path / "a.gif").stat().st_size > 0, r.stderr
    if replay:
        r = tool("replay_bag.py", run_dir / "bag", "--rate", 5)
        assert r.returncode == 0 and "replayed" in r.stdout, r.stdout + r.stderr
    return again


def assert_heading_markers(bag, sc, z) -> None:
    """The recorded markers draw each body with an arrow along its heading (the truth's)."""
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray

    from ppc_formation_ros.bag import reader

    drawn = 0
    for _, _, data, _, _ in reader.messages(bag, ["/formation/markers"]):
        msg = deserialize_message(data, MarkerArray)
        k = round((msg.markers[0].header.stamp.sec + msg.markers[0].header.stamp.nanosec * 1e-9) * sc.rate_hz)
        arrows = sorted((m.id, m.points) for m in msg.markers if m.ns == "headings")
        assert len(arrows) == sc.n
        for (i, (tail, tip)), body, th in zip(arrows, z["q"][k] - sc.robot.projection_distance * np.stack(
                [np.cos(z["heading"][k]), np.sin(z["heading"][k])], -1), z["heading"][k]):
            assert abs(tail.x - body[0]) + abs(tail.y - body[1]) <= 1e-9
            turn = math.atan2(tip.y - tail.y, tip.x - tail.x) - th
            assert abs((turn + math.pi) % (2 * math.pi) - math.pi) <= 1e-9
        drawn += 1
    assert drawn >= 5


def test_plot_run_and_animate_run_rebuild_a_unicycle_bag(unicycles, tmp_path):
    sc, out, s, z, _ = unicycles
    again = from_bag(out, tmp_path, s)
    assert again["robot"] == "unicycle" and again["saturated_steps"] == s["saturated_steps"]
    assert (tmp_path / "p" / "plots" / "headings.png").stat().st_size > 0
    assert_heading_markers(out / "bag", sc, z)


# real time on a shared 2-core machine: one retry for a scheduling stall (pytest-rerunfailures)
@pytest.mark.flaky(reruns=1)
def test_fresh_unicycle_agents_fed_from_the_bag_give_back_every_recorded_twist(unicycles, tmp_path):
    """The recorded measurements replayed into fresh agent processes (the run's params.yaml)."""
    sc, out, _, _, _ = unicycles
    inputs = [f"/agent_{i}/neighbors" for i in range(1, sc.n + 1)]
    again = replay_into_fresh_agents(out, sc, inputs, int(round((STEPS - 1) / sc.rate_hz * 1e9)), 0.5, tmp_path)
    recorded = bag_payloads(out / "bag", list(again))
    for topic in again:
        assert len(recorded[topic]) == STEPS and again[topic] == recorded[topic], topic


def _rotated(data, sc, alpha: float) -> None:
    """The whole world turned by alpha: the starts, the headings and the disturbance."""
    c, s = math.cos(alpha), math.sin(alpha)
    for agent, q, th in zip(data["agents"], sc.q0, sc.headings0):
        agent["initial"] = [float(c * q[0] - s * q[1]), float(s * q[0] + c * q[1])]
        agent["initial_heading"] = float(th + alpha)
    turned = []
    for comp in data["disturbance"]["components"]:
        ax, ay = (c, s) if comp["axis"] == "x" else (-s, c)  # R e_x, R e_y
        turned += [dict(comp, axis="x", amplitude=comp["amplitude"] * ax),
                   dict(comp, axis="y", amplitude=comp["amplitude"] * ay)]
    data["disturbance"]["components"] = turned


def _views(bag, sc) -> dict:
    """{(topic, stamp): values} of every agent's measurements and commands in a bag."""
    from ppc_formation_msgs_py import frames, raw
    from ppc_formation_ros.bag import reader

    codecs = {}
    for i in range(1, sc.n + 1):
        codecs[f"/agent_{i}/neighbors"] = raw.NeighborsCodec(frames.agent_frame(i), sc.formation.neighbors(i), 2)
        codecs[f"/agent_{i}/cmd_vel"] = raw.UnicycleTwistCodec(frames.agent_frame(i))
    out = {}
    for topic, _, data, _, _ in reader.messages(bag, list(codecs)):
        ns, values = codecs[topic].decode(data)
        out[topic, ns] = np.asarray(values, dtype=float)
    return out


def test_turning_the_whole_world_changes_no_measurement_and_no_command(unicycles, tmp_path):
    """Frame invariance through ROS: the same run in a world turned by 0.7 rad gives every
    agent the same measurements in its body frame, and the same twists, to 1e-9."""
    sc, out, _, _, _ = unicycles
    path = scenario_file(tmp_path / "turned.yaml", "pentagon_unicycle.yaml", lambda d: _rotated(d, sc, 0.7))
    turned = load_scenario(path).with_overrides(method="sampled", duration=STEPS / 1000.0)
    run(turned, "lockstep", tmp_path / "run", record=True)
    a, b = _views(out / "bag", sc), _views(tmp_path / "run" / "bag", sc)
    assert a.keys() == b.keys() and len(a) == 2 * sc.n * STEPS
    err = max(np.max(np.abs(a[key] - b[key])) for key in a)
    assert err <= 1e-9, f"max difference {err:.3g}"
    moved = max(np.max(np.abs(a[key])) for key in a if key[0].endswith("cmd_vel"))
    assert moved > 0.1  # the twists are not all zero


def test_the_drivers_limit_a_robot_whose_agent_does_not_saturate_and_every_saturated_step_counts(tmp_path):
    """TurtleBot3 burger limits: agents 2-5 saturate before they publish; agent 1 runs without
    limits (a robot computer configured wrong), so the world's driver scales its commands and
    counts each as over the limit. The driver's scaling is the agent's own: the run still equals
    the offline method, and each agent's saturated steps are the offline count."""
    from ppc_formation_ros.launcher.environment import unique_domain
    from ppc_formation_ros.launcher.processes import start_process
    from ppc_formation_ros.launcher.selection import Selection

    path = scenario_file(tmp_path / "burger.yaml", "pentagon_unicycle.yaml",
                         lambda d: d["robot"].update(preset="turtlebot3_burger"))
    sc = load_scenario(path).with_overrides(method="sampled", duration=0.3)
    out = tmp_path / "run"

    def unlimited_agent_1(env, logs):
        return start_process("agent_1_unlimited", "ppc_formation_ros.nodes.agent",
                             ["-r", "__ns:=/agent_1", "--params-file", str(out / "params.yaml"),
                              "-p", "max_linear_speed:=0.0", "-p", "max_angular_speed:=0.0"], env, logs)

    with unique_domain() as domain:
        s, z = run(sc, "lockstep", out, nodes=Selection.parse("world,agents:2-5", sc.n), domain_id=domain,
                   side_processes=[unlimited_agent_1])
    off = offline(sc)
    assert_equal_runs(z, off, "burger limits")
    assert s["saturated_steps"] == off.saturated_steps.tolist() and min(s["saturated_steps"]) > 0
    assert s["over_limit_commands"] == [int(off.saturated_steps[0]), 0, 0, 0, 0]
    assert json.loads((out / "logs" / "stats" / "agent_1.json").read_text())["saturated_steps"] == 0


def test_an_agent_whose_wheel_limit_lacks_its_wheels_exits_2_with_one_line(tmp_path):
    """The agent node asks the scenario's own check (core/robots.Robot.problem) of its parameters."""
    from ppc_formation_ros.launcher.environment import isolated_env, unique_domain
    from ppc_formation_ros.launcher.parameters import write_parameters

    sc = load_scenario(scenario_file(tmp_path / "grits.yaml", "pentagon_unicycle.yaml",
                                     lambda d: d["robot"].update(preset="gritsbot")))
    params = write_parameters(sc, "lockstep", tmp_path, tmp_path / "w.npz")
    with unique_domain() as domain:
        p = subprocess.run([sys.executable, "-m", "ppc_formation_ros.nodes.agent", "--ros-args", "-r", "__ns:=/agent_1",
                            "--params-file", str(params), "-p", "wheel_radius:=0.0"], env=isolated_env(domain),
                           capture_output=True, text=True, timeout=60)
    out = p.stdout + p.stderr
    assert p.returncode == 2 and "max_wheel_speed: needs wheel_radius and axle_length" in out, out
    assert "Traceback" not in out


@pytest.mark.parametrize("config,agents_per_process", [("pentagon_mujoco.yaml", 1), ("tetrahedron_mujoco.yaml", 1),
                                                       ("pentagon_unicycle_mujoco.yaml", 5)])
def test_a_lockstep_run_on_mujoco_equals_its_offline_twin(config, agents_per_process, tmp_path):
    """The holonomic pentagon, the holonomic tetrahedron (3-D), and the differential drive with its
    agents in one process; the drive's bag is plotted and animated."""
    sc = load_scenario(CONFIG / config).with_overrides(duration=0.3)
    record = config == "pentagon_unicycle_mujoco.yaml"
    s, z = run(sc, "lockstep", tmp_path, record=record, agents_per_process=agents_per_process)
    assert_equal_runs(z, offline(sc), config)
    assert s["plant"] == "mujoco" and s["min_funnel_margin"] > 0
    if record:
        assert from_bag(tmp_path, tmp_path, s, replay=True)["plant"] == "mujoco"


def test_a_unicycle_leader_turns_its_feedforward_into_its_body_frame(tmp_path):
    """The maneuver on unicycles: the leader node reads the leader's heading from /world/poses and
    gives it R(theta_L)^T n v_d, as the offline method does."""
    sc = load_scenario(CONFIG / "maneuver.yaml").with_overrides(method="sampled", duration=0.3, robot_model="unicycle")
    s, z = run(sc, "lockstep", tmp_path)
    assert_equal_runs(z, offline(sc), "unicycle leader")
    assert s["max_centroid_velocity_error"] is not None


def _realtime_variant(data) -> None:
    """The §6.2 pentagon (or §6.1 tetrahedron) made feasible for a 100 Hz loop, as
    config/pentagon_realtime.yaml is."""
    data["performance"]["rho_inf"] = 0.1
    data["disturbance"]["scale"] = 0.5
    data["simulation"].update(rate_hz=100, duration=4.0)


# real time on a shared 2-core machine: one retry for a scheduling stall (pytest-rerunfailures)
@pytest.mark.flaky(reruns=1)
@pytest.mark.parametrize("config", ["pentagon_unicycle.yaml", "pentagon_mujoco.yaml", "tetrahedron_mujoco.yaml",
                                    "pentagon_unicycle_mujoco.yaml"])
def test_a_realtime_run_reaches_the_shape_with_the_funnel_held(config, tmp_path):
    """Kinematic unicycles hold the points' funnel in real time; the holonomic pentagon, the
    holonomic tetrahedron (3-D) and the differential drive on MuJoCo reach the shape and report
    their margin. (At the paper's disturbance and 500 Hz the drive's loop cannot keep its period
    on this machine, and the loop watch stops it: docs/robots.md "Through ROS".)"""
    sc = load_scenario(scenario_file(tmp_path / config, config, _realtime_variant))
    s, z = run(sc, "realtime", tmp_path / "run")
    # the shape as the sampled law reaches it offline at this rate (the error swings with the
    # disturbance inside a funnel of rho_inf = 0.1: the tetrahedron's is 0.017 at 4 s, 0.07 at 6 s)
    reached = summarize(offline(sc))["final_shape_error"]
    assert s["complete"] and s["final_shape_error"] < max(0.02, 2.0 * reached), (s, reached)
    assert math.isfinite(s["min_funnel_margin"]), s
    if sc.plant == "kinematic":
        assert s["min_funnel_margin"] > 0 and s["funnel_exit_events"] == 0, s
    if sc.robot.unicycle:
        assert len(s["saturated_steps"]) == sc.n and z["heading"].shape == (sc.steps + 1, sc.n)
    # Algorithm 1 ran on the warm-up's q(0), before the first step: step 0 is answered in time
    logs = tmp_path / "run" / "logs"
    warmed = first_log_time(logs / "world.log", "warm-up at")
    assert all(first_log_time(logs / f"agent_{i}.log", "Algorithm 1 bounds") < warmed for i in range(1, sc.n + 1))


def first_log_time(log, text: str) -> float:
    """The wall time (s) of the first line of an rclpy log holding `text`."""
    line = next(line for line in log.read_text().splitlines() if text in line)
    return float(line.split("] [", 2)[1])


def test_a_restarted_unicycle_agent_leaves_the_lockstep_trajectory_unchanged(tmp_path):
    sc = load_scenario(CONFIG / "pentagon_unicycle.yaml").with_overrides(method="sampled", duration=1.0)
    out = tmp_path / "run"
    t, box = run_in_thread(sc=sc, mode="lockstep", out=out, plots=False, on_agent_exit="restart")
    wait_for(lambda: started_at(out) is not None and time.time() - started_at(out) > 0.3, 120, "the run's start")
    pid = next(pid for pid, cmd in run_processes(out).items() if b"__ns:=/agent_2" in cmd)
    os.kill(pid, signal.SIGKILL)
    t.join(timeout=180)
    res = box["r"]
    assert res.exit_code == 0, res.messages
    assert res.summary["agent_restarts"][1] == 1
    assert_equal_runs(np.load(out / "trajectory.npz"), offline(sc), "restarted")


# ------------------------------------------------------------------------------ the lab's interface
@pytest.fixture(scope="module")
def lab(unicycles, tmp_path_factory):
    """The unicycle pentagon on the lab's interface, recorded, with the world's live endpoints as a
    probe the world waits for saw them (tests/lab_probe.py)."""
    from ppc_formation_ros.launcher.processes import start_process

    sc = unicycles[0]
    out = tmp_path_factory.mktemp("lab")
    seen = out / "graph.json"

    def probe(env, logs):
        return start_process("lab_probe", None, ["-p", f"robots:={list(sc.names)}", "-p", f"output:={seen}"], env,
                             logs, script=ROOT / "tests" / "lab_probe.py")

    summary, z = run(sc, "lockstep", out / "run", record=True, interface="lab", extra_processes=[probe])
    graph = json.loads(seen.read_text())
    return sc, out / "run", summary, z, (graph["publishes"], graph["subscribes"])


def test_the_lab_interface_gives_the_same_lockstep_run(unicycles, lab):
    z_ours, z_lab = unicycles[3], lab[3]
    for key in ("q", "heading"):
        err = np.max(np.abs(z_lab[key] - z_ours[key]))
        assert err <= 1e-9, f"{key}: the lab interface's run differs by {err:.3g}"
    s = lab[2]
    assert s["interface"] == "lab" and s["dropped_messages"] == {} and s["bag_lost_messages"] == {}


def test_the_labs_world_publishes_poses_and_clock_and_takes_cmd_vel_only(lab):
    sc, _, _, _, (pubs, subs) = lab
    builtin = {"/rosout", "/parameter_events"}  # every rclpy node's
    assert set(pubs) - builtin == {"/clock", *(f"/{r}/pose" for r in sc.names)}, pubs
    assert set(subs) - builtin == {f"/{r}/cmd_vel" for r in sc.names}, subs
    assert all(pubs[f"/{r}/pose"] == ["geometry_msgs/msg/PoseStamped"] for r in sc.names)
    assert all(subs[f"/{r}/cmd_vel"] == ["geometry_msgs/msg/TwistStamped"] for r in sc.names)


def test_a_lab_bag_plots_animates_and_replays_like_any_other(lab, tmp_path):
    sc, out, s, z, _ = lab
    assert from_bag(out, tmp_path, s, replay=True)["robot"] == "unicycle"
    assert_heading_markers(out / "bag", sc, z)  # drawn from the robots' poses


def test_points_on_the_lab_interface_are_measured_in_their_own_rotated_frames(tmp_path):
    """The tetrahedron (3-D) in seeded frames: each pose's orientation is its agent's R_i, and
    each bridge measures in it; the run equals the offline method (and so our interface's run)."""
    sc = load_scenario(CONFIG / "tetrahedron.yaml").with_overrides(method="sampled", duration=0.3, frame_seed=2)
    _, z = run(sc, "lockstep", tmp_path, interface="lab", stamped_cmd_vel=False)
    assert_equal_runs(z, offline(sc), "tetrahedron on the lab interface, Twist commands")


def test_a_robot_whose_pose_stops_is_stopped_by_its_bridge_and_the_run_goes_on(tmp_path):
    """The motion capture loses robot_5 at t = 0.2 s (its pose is no longer published): its bridge,
    in the one agents' process, stops it with zero commands and a WARN; its neighbours' bridges
    measure it at its last pose, and the others go on to the end."""
    sc = load_scenario(CONFIG / "pentagon_unicycle.yaml").with_overrides(method="sampled", duration=STEPS / 1000.0)
    out = tmp_path / "run"
    s, z = run(sc, "lockstep", out, interface="lab", lost_tracking=("robot_5@0.2",), agents_per_process=sc.n)
    k0 = 200
    assert s["complete"] and s["dropped_messages"] == {}
    assert np.all(z["q"][k0:, 4] == z["q"][k0, 4]) and np.all(z["heading"][k0:, 4] == z["heading"][k0, 4])
    assert np.ptp(z["q"][k0:, :4], axis=0).min() > 1e-4  # every other robot still moves
    stats = {i: json.loads((out / "logs" / "stats" / f"pose_bridge_{i}.json").read_text()) for i in (1, 4, 5)}
    assert stats[5]["pose_zero_commands"] == STEPS - k0
    assert stats[1]["held_neighbor_steps"] == stats[4]["held_neighbor_steps"] == STEPS - k0
    log = (out / "logs" / "agents_1-5.log").read_text()
    assert "no pose of robot_5 for 0.5 s: stopping it (zero command)" in log
