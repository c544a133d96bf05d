"""Scale (issue 8): generated 3D formations of 50 and 100 agents through the real system, with
no discovery flag (past 32 processes the launcher starts a Discovery Server of its own)."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from ppc_formation_ros.core.generate import GeneratorOptions, generate
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.launcher import run_formation
from ppc_formation_ros.launcher.parameters import clock_steps

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _scenario(tmp_path: Path, n: int, duration: float, frame_seed: int | None = 1):
    text, _, _ = generate(n, 3, seed=1, opt=GeneratorOptions(duration=1.0))
    path = tmp_path / f"generated_{n}.yaml"
    path.write_text(text)
    return load_scenario(path).with_overrides(duration=duration, frame_seed=frame_seed)


@pytest.fixture(scope="module")
def fifty(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fifty")
    sc = _scenario(tmp, 50, 0.3)
    said = []
    res = run_formation(sc, "lockstep", tmp / "one", plots=False, report=said.append)
    assert res.exit_code == 0, res.messages
    return sc, tmp, said


def test_fifty_agents_one_process_each_equal_the_offline_oracle(fifty):
    sc, tmp, said = fifty
    assert any("Discovery Server" in m for m in said), "51 processes must not rely on LOCALHOST discovery"
    assert (tmp / "one" / "logs" / "discovery_server.log").exists()
    q = np.load(tmp / "one" / "trajectory.npz")["q"]
    assert q.shape == (sc.steps + 1, 50, 3)
    assert np.max(np.abs(q - simulate(sc).q)) < 1e-9


def test_fifty_agents_ten_per_process_give_the_identical_trajectory(fifty):
    sc, tmp, _ = fifty
    res = run_formation(sc, "lockstep", tmp / "grouped", plots=False, report=lambda m: None, agents_per_process=10)
    assert res.exit_code == 0, res.messages
    a = np.load(tmp / "one" / "trajectory.npz")["q"]
    b = np.load(tmp / "grouped" / "trajectory.npz")["q"]
    np.testing.assert_array_equal(a, b)


def test_a_hundred_agents_complete_with_recording_and_exact_bag_counts(tmp_path):
    sc = _scenario(tmp_path, 100, 0.1)
    res = run_formation(sc, "lockstep", tmp_path / "run", plots=False, report=lambda m: None, record=True,
                        agents_per_process=10)
    assert res.exit_code == 0, res.messages
    info = yaml.safe_load((tmp_path / "run" / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    got = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    for i in range(1, sc.n + 1):
        for topic in ("neighbors", "cmd_vel", "edges"):
            assert got[f"/agent_{i}/{topic}"] == sc.steps, (i, topic)
    assert got["/world/poses"] == sc.steps + 1 and got["/clock"] == len(clock_steps(sc.steps, sc.rate_hz))
