"""`run_formation --single-process`: every node of a run in one process (nodes/container.py).
The same nodes and topics as one process per robot, so the same trajectory, and a complete bag."""
import json
import subprocess
import sys

import numpy as np
import pytest
from rclpy.task import Future

from conftest import CONFIG, ROOT
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.launcher import run_formation
from ppc_formation_ros.nodes import container
from ppc_formation_ros.nodes.spin import _all_or_failure
from ros_helpers import bag_counts, bag_metadata, expected_counts, interrupted_run


@pytest.mark.ros
def test_one_process_run_with_a_leader_equals_the_oracle_and_records_every_message(tmp_path):
    """The maneuver (a leader node) in rotated frames, recorded: the nodes' trajectory is the
    offline oracle's, every topic's count is exact, and only one ROS process ran."""
    sc = load_scenario(CONFIG / "maneuver.yaml").with_overrides(method="sampled", duration=1.0, frame_seed=3)
    said = []
    res = run_formation(sc, "lockstep", tmp_path, plots=False, record=True, single_process=True,
                        report=said.append)
    assert res.exit_code == 0, res.messages
    assert any("started 1 processes (all nodes in one)" in m for m in said), said
    assert sorted(p.name for p in (tmp_path / "logs").glob("*.log")) == ["container.log"]
    q = np.load(tmp_path / "trajectory.npz")["q"]
    assert np.max(np.abs(q - simulate(sc).q)) < 1e-9
    got = bag_counts(tmp_path / "bag")
    # the leader answers every /world/poses message, the last one (t_N) included
    want = expected_counts(sc.n, sc.steps) | {f"/agent_{sc.leader}/feedforward": sc.steps + 1}
    assert {t: got[t] for t in want} == want
    assert got["/formation/markers"] >= 20  # 20 a second of sim time: the markers node ran too


@pytest.mark.ros
def test_ctrl_c_stops_a_busy_one_process_run_and_keeps_its_bag_and_partial_run(tmp_path):
    """A lockstep executor that always has work never reached its spin timeout: SIGINT went
    unheard and the launcher had to SIGKILL the process, with no summary and an unfinished
    bag."""
    out = tmp_path / "run"
    code, text = interrupted_run(out, "--single-process")
    assert code == 130, text
    assert "had to send" not in text, text
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["steps"] > 100
    _, in_meta = bag_metadata(out / "bag")
    assert dict(bag_counts(out / "bag")) == {t: c for t, c in in_meta.items() if c}
    assert abs(in_meta["/world/poses"] - (s["steps"] + 1)) <= 1


@pytest.mark.parametrize("extra,word", [(["--on-agent-exit", "restart"], "--on-agent-exit"),
                                        (["--agents-per-process", "2"], "--agents-per-process"),
                                        (["--nodes", "world", "--domain-id", "7"], "--nodes")])
def test_what_one_process_cannot_do_exits_2_with_one_line(tmp_path, extra, word):
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_formation.py"), str(CONFIG / "pentagon.yaml"),
                        "--duration", "0.1", "--single-process", "--out", str(tmp_path / "run"), *extra],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "--single-process" in lines[0] and word in lines[0], p.stderr
    assert not (tmp_path / "run").exists()


def test_the_container_parses_its_nodes_and_refuses_the_rest():
    assert container.parse(["container", "--agents", "1,2,3", "--recorder"]) == dict(
        agents=[1, 2, 3], leader=False, recorder=True, markers=False)
    for bad in (["c", "--agents", "1,x"], ["c", "--agents"], ["c", "--world"]):
        with pytest.raises(ValueError):
            container.parse(bad)


def test_a_process_ends_when_its_deciders_are_done_or_any_node_fails():
    world, recorder, agent = Future(), Future(), Future()
    done = _all_or_failure([world, recorder], [agent])
    agent.set_result(0)  # an agent that is done does not end the process
    world.set_result(0)
    assert not done.done()
    recorder.set_result(0)
    assert done.done() and done.result() == 0
    world, agent = Future(), Future()
    done = _all_or_failure([world], [agent])
    agent.set_result(3)  # one that fails ends it at once, with its code
    assert done.done() and done.result() == 3
