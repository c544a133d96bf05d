"""How robots that are not points reach the ROS system without starting it: the launcher's
parameters and flags, the hosts' command lines, the Monte Carlo study's --robot, and bad input
(one line, exit 2, nothing written)."""
import subprocess
import sys

import numpy as np
import pytest
import yaml

from conftest import CONFIG, ROOT
from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.core.scenario import load_scenario


def test_every_node_gets_the_robot_and_the_lab_interface_from_the_launcher(tmp_path):
    from ppc_formation_ros.launcher.parameters import LabSettings, write_parameters

    sc = load_scenario(CONFIG / "pentagon_unicycle.yaml").with_overrides(method="sampled", projection_distance=0.05)
    params = yaml.safe_load(write_parameters(sc, "lockstep", tmp_path, tmp_path / "w.npz", record_to=tmp_path / "bag",
                                             lab=LabSettings(lost_tracking=("robot_2@1.5",))).read_text())
    world = params["/world"]["ros__parameters"]
    assert (world["robot_model"], world["projection_distance"], world["plant"]) == ("unicycle", 0.05, "kinematic")
    assert world["interface"] == "lab" and world["lost_tracking"] == ["robot_2@1.5"]
    agent = params["/agent_3/agent"]["ros__parameters"]
    assert agent["robot_model"] == "unicycle" and agent["projection_distance"] == 0.05
    assert agent["measurement_writers"] == ["/agent_3/pose_bridge", "/world"]
    bridge = params["/agent_3/pose_bridge"]["ros__parameters"]
    assert bridge["robot"] == "robot_3" and bridge["neighbors"] == sc.formation.neighbors(3)
    assert bridge["neighbor_robots"] == [f"robot_{j}" for j in sc.formation.neighbors(3)]
    rec = params["/recorder"]["ros__parameters"]
    assert "/robot_3/pose" in rec["world_topics"] and "/world/poses" not in rec["world_topics"]
    assert yaml.safe_load(str(rec["run"]))["interface"] == "lab"


def test_each_host_builds_the_same_robots_and_interface():
    from ppc_formation_ros.launcher.multi_host import host_arguments
    from ppc_formation_ros.launcher.options import RunOptions

    sc = load_scenario(CONFIG / "pentagon_unicycle_mujoco.yaml").with_overrides(projection_distance=0.04)
    opts = RunOptions(interface="lab", lost_tracking=("robot_1@2",), max_restarts=0)
    args = host_arguments(sc, opts, ROOT / "runs" / "h", "agents:1", 42)
    p = cli.ArgumentParser()
    cli.add_scenario_args(p, methods=False)
    parsed, rest = p.parse_known_args(args)
    again = cli.scenario_from_args(parsed, method="sampled")
    assert again.robot == sc.robot and again.plant == "mujoco" and np.array_equal(again.headings0, sc.headings0)
    assert rest[rest.index("--interface") + 1] == "lab" and "--lose-tracking=robot_1@2" in rest


def test_the_monte_carlo_study_runs_a_formation_on_unicycles(tmp_path):
    from ppc_formation_ros.study.runner import Plan, load_config, read_results, robot_spec, run_study

    spec = robot_spec("config/pentagon.yaml", "unicycle", 0.05)
    cfg = load_config(spec)
    assert cfg.scenario.robot.unicycle and cfg.scenario.robot.projection_distance == 0.05
    assert cfg.digest != load_config("config/pentagon.yaml").digest  # a formation of its own
    plan = Plan(configs=(cfg,), scales=("0.1",), draws=(0,), laws=("ppc",), disturbance_scales=(0.0,),
                master_seed=1, method="sampled", rate_hz=100.0, duration=1.0)
    run_study(plan, tmp_path, workers=0, progress=False)
    (row,) = read_results(tmp_path / "results.csv")
    assert row["formation"] == spec and row["outcome"] in ("right_shape", "not_converged")


def _run_formation(*args, env=None):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "run_formation.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=120, env=env)


@pytest.mark.parametrize("config,args,says", [
    ("maneuver.yaml", ["--interface", "lab"], "no leader"),
    ("pentagon_unicycle.yaml", ["--interface", "lab", "--unstamped-cmd-vel", "--mode", "realtime"], "Twist"),
    ("pentagon_unicycle.yaml", ["--lose-tracking", "robot_1@1"], "--interface lab"),
    ("tetrahedron.yaml", ["--robot", "unicycle"], "planar"),
    ("pentagon.yaml", ["--robot", "unicycle", "--projection-distance", "-1"], "projection_distance"),
])
def test_bad_robot_and_interface_flags_exit_2_with_one_line(config, args, says, tmp_path):
    r = _run_formation(CONFIG / config, *args, "--out", tmp_path / "out")
    assert r.returncode == cli.EXIT_BAD_INPUT and r.stderr.count("\n") == 1 and says in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "out").exists()


def test_a_missing_mujoco_stops_the_launcher_in_one_line(tmp_path):
    fake = tmp_path / "site" / "mujoco"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ModuleNotFoundError(\"No module named 'mujoco'\", name='mujoco')\n")
    import os

    env = dict(os.environ, PYTHONPATH=f"{tmp_path / 'site'}:{':'.join(sys.path)}")
    r = _run_formation(CONFIG / "pentagon_mujoco.yaml", "--out", tmp_path / "out", env=env)
    assert r.returncode == cli.EXIT_BAD_INPUT and r.stderr.count("\n") == 1 and "mujoco" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "out").exists()
