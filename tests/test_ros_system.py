"""The decentralized ROS 2 system, with real processes: oracles, frames, the demo, bad input.
The lockstep runs of the tests selected are made two at a time before the first of them
(ros_helpers.prefetch): lockstep is deterministic, and each run keeps about one core busy."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import CONFIG, ROOT, selected_here
from ppc_formation_ros.core.metrics import SUMMARY_KEYS
from ppc_formation_ros.core.simulate import simulate
from ros_helpers import prefetch, ros_run, ros_run_again, ros_run_dir

pytestmark = pytest.mark.ros
ORACLE = dict(duration=2.0, rate_hz=1000.0)  # the pentagon's oracle run, and its frames' runs
FRAMES = {"pentagon.yaml": ORACLE, "tetrahedron.yaml": dict(duration=2.0)}
SEEDS = (1, 2)
MANEUVER = dict(duration=2.0, frame_seed=3)


def _lockstep_runs(name: str) -> list:
    """The (config, ros_run arguments) of the lockstep runs the test named `name` makes."""
    base, _, param = name.partition("[")
    if base == "test_lockstep_pentagon_matches_the_offline_sampled_oracle":
        law = param.rstrip("]")
        return [("pentagon.yaml", dict(ORACLE, **({} if law == "ppc" else {"controller": law})))]
    if base == "test_world_trajectories_do_not_depend_on_the_agents_frames":
        config = param.split("-")[0]
        return [(config, FRAMES[config])] + [(config, dict(FRAMES[config], frame_seed=seed)) for seed in SEEDS]
    if base == "test_lockstep_maneuver_centroid_moves_by_dt_v_d_each_step":
        return [("maneuver.yaml", MANEUVER)]
    return []


@pytest.fixture(scope="module")
def runs(request, tmp_path_factory):
    root = tmp_path_factory.mktemp("ros_runs")
    mine = selected_here(request)
    prefetch(root, [spec for name in mine for spec in _lockstep_runs(name)])
    return root


@pytest.mark.parametrize("law", ["ppc", "robust_conventional"])
def test_lockstep_pentagon_matches_the_offline_sampled_oracle(runs, pentagon, law):
    """The agents' float path (and the robust law's D_hat in each agent) against the core's
    stacked offline law."""
    overrides = {} if law == "ppc" else {"controller": law}
    sc, summary, z = ros_run(runs, "pentagon.yaml", **ORACLE, **overrides)
    offline = simulate(pentagon.with_overrides(method="sampled", duration=2.0, rate_hz=1000.0, law=law))
    assert z["q"].shape == offline.q.shape == (2001, 5, 2)
    np.testing.assert_array_equal(z["t"], offline.t)
    err = np.max(np.abs(z["q"] - offline.q), axis=(1, 2))
    assert np.all(err <= 1e-9), f"max |q_ros - q_offline| = {err.max():.3g} at step {err.argmax()}"
    assert tuple(summary)[: len(SUMMARY_KEYS)] == SUMMARY_KEYS
    assert summary["steps"] == 2000 and summary["method"] == "sampled" and summary["rate_hz"] == 1000.0
    for key in ("e", "e_upper", "e_lower"):
        np.testing.assert_allclose(z[key], getattr(offline, key), atol=1e-9)


@pytest.mark.parametrize("config,overrides", list(FRAMES.items()))
def test_world_trajectories_do_not_depend_on_the_agents_frames(runs, config, overrides):
    """The decentralized law is invariant to every agent's frame rotation (paper Remark 6). The
    pentagon's unrotated run is the oracle test's (the same arguments: one run)."""
    sc, _, z = ros_run(runs, config, **overrides)
    ref = z["q"]
    # and the run in identity frames is the offline oracle's (3D here, for the tetrahedron)
    oracle = simulate(sc).q
    assert ref.shape == oracle.shape and np.max(np.abs(ref - oracle)) <= 1e-9
    for seed in SEEDS:
        q = ros_run(runs, config, frame_seed=seed, **overrides)[2]["q"]
        # the frames were rotated: the world's record of them is not the identity
        rotations = np.load(ros_run_dir(runs, config, frame_seed=seed, **overrides) / "world.npz")["rotations"]
        assert min(np.max(np.abs(r - np.eye(sc.m))) for r in rotations) > 1e-3
        err = np.max(np.abs(q - ref))
        assert err <= 1e-9, f"seed {seed}: world trajectories differ by {err:.3g}"


def test_lockstep_maneuver_centroid_moves_by_dt_v_d_each_step(runs, maneuver):
    """The leader in its own process: n v_d(t) moves the centroid, and the whole run is the
    offline oracle's, feed-forward and rotated frames included."""
    sc, summary, z = ros_run(runs, "maneuver.yaml", **MANEUVER)
    assert np.max(np.abs(z["q"] - simulate(sc).q)) <= 1e-9
    c = z["q"].mean(axis=1)
    v_d = np.array([maneuver.v_d.value(t) for t in z["t"][:-1]])
    np.testing.assert_allclose(np.diff(c, axis=0), v_d * 1e-3, atol=1e-9, rtol=0)
    assert summary["max_centroid_velocity_error"] < 1e-6


# real time on a shared 2-core machine: one retry for a scheduling stall (pytest-rerunfailures)
@pytest.mark.flaky(reruns=1)
def test_realtime_demo_holds_its_funnel_at_100hz_and_reports_latency(runs):
    """The README demo's ROS part: realtime at 100 Hz, rotated frames, on a scenario that the
    feasibility analysis passes at 100 Hz; it holds its funnel; latency is in summary.json."""
    from ppc_formation_ros.core.feasibility import analyze
    from ppc_formation_ros.core.scenario import load_scenario

    assert "pentagon_realtime.yaml" in (ROOT / "scripts" / "demo.py").read_text()
    sc0 = load_scenario(CONFIG / "pentagon_realtime.yaml")
    assert sc0.rate_hz == 100.0 and analyze(sc0, 100.0).verdict == "feasible"
    sc, summary, z = ros_run_again(runs, "pentagon_realtime.yaml", mode="realtime", frame_seed=7)
    assert summary["steps"] == 1000 and summary["rate_hz"] == 100.0
    # the bounds are the system's, not the machine's: half the commands answer within their
    # period, and 99 % within the command timeout (3 periods), past which the world stops a robot
    # rather than apply its command (docs/reliability.md "Stale data stops the robot")
    from ppc_formation_ros.launcher.parameters import STALE_PERIODS

    assert 0 < summary["latency_p50_ms"] <= summary["latency_p99_ms"] < STALE_PERIODS * 1e3 / sc0.rate_hz
    assert summary["latency_p50_ms"] < 10.0  # half the commands answer within their 10 ms period
    assert 0.8 < summary["real_time_factor"] < 1.2
    assert np.all(np.isfinite(z["q"]))
    assert summary["min_funnel_margin"] > 0 and summary["funnel_violation_samples"] == 0
    assert summary["final_shape_error"] < 0.01


def test_no_agent_subscribes_to_world_topics(tmp_path):
    """An agent never receives a world-frame quantity: check the live ROS graph."""
    import rclpy
    from rclpy.context import Context

    from ppc_formation_ros.core.scenario import load_scenario
    from ppc_formation_ros.launcher.environment import isolated_env, unique_domain
    from ppc_formation_ros.launcher.parameters import write_parameters
    from ppc_formation_ros.launcher.processes import start_process as _start, stop_all

    sc = load_scenario(CONFIG / "maneuver.yaml").with_overrides(method="sampled")
    with unique_domain() as domain:
        env = isolated_env(domain)
        params = write_parameters(sc, "lockstep", tmp_path, tmp_path / "w.npz")
        procs = [_start(f"agent_{i}", "ppc_formation_ros.nodes.agent",
                        ["-r", f"__ns:=/agent_{i}", "--params-file", str(params)], env, tmp_path)
                 for i in range(1, sc.n + 1)]
        old = dict(os.environ)
        os.environ.update(env)
        ctx = Context()
        try:
            rclpy.init(context=ctx)
            node = rclpy.create_node("graph_probe", context=ctx)
            deadline = time.monotonic() + 30
            subs = {}
            while time.monotonic() < deadline:
                names = {(ns, n) for n, ns in node.get_node_names_and_namespaces()}
                if all((f"/agent_{i}", "agent") in names for i in range(1, sc.n + 1)):
                    subs = {i: dict(node.get_subscriber_names_and_types_by_node("agent", f"/agent_{i}"))
                            for i in range(1, sc.n + 1)}
                    if all(f"/agent_{i}/neighbors" in subs[i] for i in subs):
                        break
                time.sleep(0.1)
            assert subs, "the agents did not appear in the graph"
            for i, topics in subs.items():
                assert not [t for t in topics if t.startswith("/world")], f"agent {i} subscribes {topics}"
                assert topics[f"/agent_{i}/neighbors"] == ["sensor_msgs/msg/PointCloud2"]
                expected = {f"/agent_{i}/neighbors", "/clock"}
                if i == sc.leader:
                    expected.add(f"/agent_{i}/feedforward")
                assert set(topics) == expected, topics
            node.destroy_node()
        finally:
            ctx.try_shutdown()
            os.environ.clear()
            os.environ.update(old)
            stop_all(procs, lambda m: None)
    assert all(p.returncode == 0 for p in procs), [(p.name, p.returncode) for p in procs]


def _launcher(*args, **kw):
    return subprocess.Popen([sys.executable, str(ROOT / "scripts" / "run_formation.py"), *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


def test_launcher_bad_input_exits_2_and_writes_nothing(tmp_path):
    p = _launcher(CONFIG / "pentagon.yaml", "--rate", "0", "--out", tmp_path / "o")
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 2 and "simulation.rate_hz" in out and "Traceback" not in out
    assert not (tmp_path / "o").exists()


def test_launcher_stops_cleanly_on_ctrl_c(tmp_path):
    p = _launcher(CONFIG / "pentagon.yaml", "--duration", "60", "--out", tmp_path / "o", "--no-plots")
    deadline = time.monotonic() + 60
    lines = []
    while time.monotonic() < deadline:  # wait until the run is stepping
        line = p.stdout.readline()
        lines.append(line)
        if "[world] t =" in line:
            break
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=60)
    text = "".join(lines) + out
    assert p.returncode == 130, text
    assert "interrupted" in text
    assert "had to send SIGKILL" not in text
    leftover = subprocess.run(["pgrep", "-f", str(tmp_path / "o")], capture_output=True, text=True).stdout
    assert leftover.strip() == "", f"processes left running: {leftover}"


def test_launcher_writes_the_run_directory(runs):
    sc, summary, z = ros_run(runs, "pentagon.yaml", **ORACLE)
    run_dir = ros_run_dir(runs, "pentagon.yaml", **ORACLE)
    on_disk = json.loads((run_dir / "summary.json").read_text())
    assert on_disk["steps"] == 2000 and on_disk["wall_time_s"] > 0
    assert on_disk["rt_priority"] == 0  # lockstep: normal scheduling unless asked (runtime/scheduling.py)
    assert (run_dir / "params.yaml").exists() and (run_dir / "logs" / "world.log").exists()


@pytest.mark.parametrize("config,seed", [("pentagon.yaml", 1), ("tetrahedron.yaml", 2)])
def test_seeded_frames_really_rotate_what_each_agent_measures(tmp_path, config, seed):
    """What agent i receives differs from the world-frame relative position and equals
    R_i^T (q_j - q_i) of the truth (R_i and q from /world/poses at the same stamp)."""
    from ppc_formation_ros.core.scenario import load_scenario
    from ppc_formation_ros.launcher import run_formation
    from ppc_formation_ros.launcher.processes import start_process as _start

    sc = load_scenario(CONFIG / config).with_overrides(method="sampled", duration=0.1, frame_seed=seed)
    probe_out = tmp_path / "probe.npz"

    def probe(env, logs):
        return _start("probe", None, ["-p", f"n:={sc.n}", "-p", f"m:={sc.m}", "-p", "steps:=20",
                                      "-p", f"output:={probe_out}"], env, logs, script=ROOT / "tests" / "probe_node.py")

    res = run_formation(sc, "lockstep", tmp_path / "run", plots=False, extra_processes=[probe])
    assert res.exit_code == 0, res.messages
    z = np.load(probe_out)
    stamps = sorted(int(k[2:]) for k in z.files if k.startswith("q_"))
    assert len(stamps) == 20
    checked = 0
    for ns in stamps:
        q, rots = z[f"q_{ns}"], z[f"r_{ns}"]
        for i in range(1, sc.n + 1):
            ids, rel = z[f"ids_{i}_{ns}"], z[f"rel_{i}_{ns}"]
            assert str(z[f"frame_{i}_{ns}"]) == f"agent_{i}"
            assert list(ids) == sc.formation.neighbors(i)
            world_rel = q[ids - 1] - q[i - 1]
            np.testing.assert_allclose(rel, world_rel @ rots[i - 1], atol=1e-12)
            assert np.max(np.abs(rel - world_rel)) > 1e-3, f"agent {i}'s frame is not rotated"
            checked += 1
    assert checked == 20 * sc.n


def test_a_naive_law_fails_safely_through_ros(tmp_path):
    """ppc_exact at 100 Hz leaves its funnel, then the law's domain: the agents report each
    funnel exit and their commands stay finite; the world stops the robots at the first step at
    which an edge is past its sensing radius or inside its collision radius (the offline
    oracle's step), and the run exits 3 with the summary and trajectory of the steps done."""
    from ppc_formation_ros.core.scenario import load_scenario
    from ppc_formation_ros.launcher import run_formation

    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", law="ppc_exact", rate_hz=100.0,
                                                                duration=3.0)
    offline = simulate(sc)
    i, j = sc.formation.edge_index
    dist = np.linalg.norm(offline.q[:, i] - offline.q[:, j], axis=2)
    r_s, r_c = sc.edge_radii()
    lost = int(np.flatnonzero(np.any((dist >= r_c) | (dist <= r_s), axis=1))[0])
    said = []
    res = run_formation(sc, "lockstep", tmp_path, plots=False, report=said.append)
    assert res.exit_code == 3, said
    s = res.summary
    assert s["loop_lost_at"] == offline.t[lost] and s["steps"] == lost and not s["complete"]
    assert any("left the law's domain" in line and f"t = {offline.t[lost]:.6g} s" in line for line in said), said
    assert s["funnel_exit_events"] > 0 and s["funnel_violation_samples"] > 0
    assert any("funnel:" in line and "exit events" in line for line in said)
    assert any("UNSTABLE" in line for line in said)  # predicted before the run
    assert s["dropped_messages"] == {}  # no measurement of the lost state went out
    z = np.load(tmp_path / "trajectory.npz")
    assert np.all(np.isfinite(z["q"])) and np.max(np.abs(z["q"] - offline.q[:lost + 1])) <= 1e-9
    logs = "".join((tmp_path / "logs" / f"agent_{i}.log").read_text() for i in range(1, 6))
    assert "left its funnel by" in logs


def test_a_partial_launch_with_the_leader_but_not_the_world_ends_with_its_agents(tmp_path):
    """Two launches of one run on one domain (docs/multi_host.md): the world's, and one with the
    leader and every agent. The second ends once its agents answered the last step, its leader
    stopped then, not at the run's time limit (the leader never ends by itself)."""
    from ppc_formation_ros.core.scenario import load_scenario
    from ppc_formation_ros.launcher.environment import unique_domain
    from ppc_formation_ros.launcher.selection import Selection
    from ros_helpers import run_in_thread

    sc = load_scenario(CONFIG / "maneuver.yaml").with_overrides(method="sampled", duration=0.3)
    with unique_domain() as domain:
        t0 = time.monotonic()
        tw, world = run_in_thread(sc=sc, mode="lockstep", out=tmp_path / "world", plots=False, domain_id=domain,
                                  nodes=Selection.parse("world", sc.n))
        ta, agents = run_in_thread(sc=sc, mode="lockstep", out=tmp_path / "agents", plots=False, domain_id=domain,
                                   nodes=Selection.parse("leader,agents:all", sc.n))
        ta.join(timeout=180)
        took = time.monotonic() - t0
        tw.join(timeout=60)
    assert world["r"].exit_code == 0, world["r"].messages
    assert agents["r"].exit_code == 0, agents["r"].messages
    assert world["r"].summary["complete"]
    assert took < 60, took
