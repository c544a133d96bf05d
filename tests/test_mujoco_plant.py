"""The MuJoCo plant: deterministic, stepped like the kinematic plants, the holonomic pentagon and
tetrahedron reach their shapes, the differential drive drives, and a missing mujoco is one line."""
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIG, ROOT
from ppc_formation_ros.core.metrics import summarize
from ppc_formation_ros.core.plant import Pose
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.plants import mjcf

mujoco = pytest.importorskip("mujoco", reason="the MuJoCo plant needs the mujoco package (requirements.txt)")
from ppc_formation_ros.plants import make_plant  # noqa: E402
from ppc_formation_ros.plants.mujoco_plant import MujocoPlant, PlantUnstable  # noqa: E402


def run(sc):
    return simulate(sc, make_plant(sc))


@pytest.mark.parametrize("config", ["pentagon_mujoco.yaml", "pentagon_unicycle_mujoco.yaml"])
def test_two_runs_are_bit_identical(config):
    sc = load_scenario(CONFIG / config).with_overrides(duration=0.3)
    a, b = run(sc), run(sc)
    assert np.array_equal(a.q, b.q)
    assert (a.heading is None) == (b.heading is None) and (a.heading is None or np.array_equal(a.heading, b.heading))


def test_a_step_depends_on_its_arguments_only(pentagon):
    """What lets the world node step the plant as the offline method does."""
    sc = load_scenario(CONFIG / "pentagon_mujoco.yaml")
    plant = make_plant(sc)
    s0 = plant.initial_state(sc.initial_pose())
    u = np.full((sc.n, sc.m), 0.3)
    s1 = plant.step(s0, 0.0, sc.dt, u)
    plant.step(plant.step(s1, sc.dt, 2 * sc.dt, -u), 2 * sc.dt, 3 * sc.dt, u)  # anything in between
    assert np.array_equal(plant.step(s0, 0.0, sc.dt, u), s1)
    np.testing.assert_array_equal(plant.pose(s0).p, sc.q0)


@pytest.mark.parametrize("config, duration, shape", [("pentagon_mujoco.yaml", 8.0, 5e-3),
                                                     ("tetrahedron_mujoco.yaml", 10.0, 2e-3)])
def test_the_holonomic_formations_reach_their_shape_in_their_funnels(config, duration, shape):
    sc = load_scenario(CONFIG / config).with_overrides(duration=duration)
    s = summarize(run(sc))
    assert s["plant"] == "mujoco" and s["final_shape_error"] < shape and s["min_funnel_margin"] > 0, s


def test_the_differential_drive_pentagon_reaches_its_shape():
    sc = load_scenario(CONFIG / "pentagon_unicycle_mujoco.yaml").with_overrides(duration=8.0)
    s = summarize(run(sc))
    assert s["final_shape_error"] < 0.02 and s["robot"] == "unicycle" and s["plant"] == "mujoco", s


def test_the_differential_drive_drives_and_turns_as_its_wheels_say():
    sc = load_scenario(CONFIG / "pentagon_unicycle_mujoco.yaml").with_overrides(disturbance_scale=0.0)
    plant = make_plant(sc)
    state = plant.initial_state(sc.initial_pose())
    vw = np.tile([0.2, 0.0], (sc.n, 1))
    vw[1] = [0.0, 1.0]
    for k in range(1000):  # 1 s
        state = plant.step(state, k * sc.dt, (k + 1) * sc.dt, vw)
    pose = plant.pose(state)
    start = sc.initial_pose()
    moved = np.linalg.norm(pose.p - start.p, axis=1)
    assert np.all(np.abs(moved[[0, 2, 3, 4]] - 0.2) < 0.02) and moved[1] < 0.01
    turn = np.angle(np.exp(1j * (pose.heading - start.heading)))
    assert np.all(np.abs(turn[[0, 2, 3, 4]]) < 0.02) and abs(turn[1] - 1.0) < 0.2  # the wheels scrub


def test_an_unstable_simulation_is_reported_not_reset():
    sc = load_scenario(CONFIG / "pentagon_mujoco.yaml")
    plant = make_plant(sc)
    state = plant.initial_state(sc.initial_pose())
    nq, nv = plant.model.nq, plant.model.nv
    state[1 + nq:1 + nq + nv] = 1e300  # the state's velocities
    with pytest.raises(PlantUnstable, match="unstable"):
        plant.step(state, 0.0, sc.dt, np.zeros((sc.n, sc.m)))


def test_the_models_carry_the_scenarios_numbers():
    sc = load_scenario(CONFIG / "pentagon_unicycle_mujoco.yaml")
    plant = MujocoPlant(sc)
    m = plant.model
    assert m.opt.timestep == sc.mujoco.timestep and m.nu == 2 * sc.n
    np.testing.assert_array_equal(m.actuator_forcerange[:, 1], sc.mujoco.torque_limit)
    np.testing.assert_array_equal(m.actuator_gainprm[:, 0], sc.mujoco.wheel_gain)
    assert plant.force_gain == sc.mujoco.disturbance_gain
    pose = plant.pose(plant.initial_state(sc.initial_pose()))
    np.testing.assert_allclose(pose.p, sc.initial_pose().p, atol=1e-15)
    np.testing.assert_allclose(np.cos(pose.heading - sc.headings0), 1.0, atol=1e-15)
    holo = MujocoPlant(load_scenario(CONFIG / "tetrahedron_mujoco.yaml"))
    assert holo.model.nq == 12 and isinstance(holo.pose(holo.initial_state(Pose(np.zeros((4, 3)), None))), Pose)
    assert "autoreset" in mjcf.NO_RESET


def test_a_missing_mujoco_is_one_line_and_exit_2(tmp_path):
    fake = tmp_path / "site" / "mujoco"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ModuleNotFoundError(\"No module named 'mujoco'\", name='mujoco')\n")
    env = {"PYTHONPATH": f"{tmp_path / 'site'}:{':'.join(sys.path)}", "PATH": "/usr/bin:/bin"}
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "simulate.py"), str(CONFIG / "pentagon_mujoco.yaml"),
                        "--duration", "0.01", "--out", str(tmp_path / "out")], capture_output=True, text=True,
                       timeout=120, env=env)
    assert r.returncode == 2 and r.stdout == "" and r.stderr.count("\n") == 1, r.stderr
    assert "mujoco" in r.stderr and "Traceback" not in r.stderr and not (tmp_path / "out").exists()
