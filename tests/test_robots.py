"""Unicycles through the near-identity map: the map, the arc, saturation, frame invariance, the
pentagon, bad input; and single integrators stepping through the plant as they did by hand."""
import copy
import subprocess
import sys

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import CONFIG, ROOT
from test_bad_input import _set
from ppc_formation_ros.core import robots as rb
from ppc_formation_ros.core.controller import FormationController
from ppc_formation_ros.core.errors import ScenarioError
from ppc_formation_ros.core.feasibility import robot_feasibility
from ppc_formation_ros.core.metrics import summarize
from ppc_formation_ros.core.plant import KinematicUnicycle, Pose, arc_step, kinematic_plant, plant_step
from ppc_formation_ros.core.scenario import load_scenario, scenario_from_dict
from ppc_formation_ros.core.simulate import PeriodIntegrals, sample_time, simulate

PENTAGON = yaml.safe_load((CONFIG / "pentagon.yaml").read_text())
UNICYCLE = yaml.safe_load((CONFIG / "pentagon_unicycle.yaml").read_text())
finite = st.floats(-3.0, 3.0, allow_nan=False)


def unicycle(**kw):
    return rb.Robot(model="unicycle", projection_distance=kw.pop("d", 0.07), **kw)


@settings(max_examples=200, deadline=None)
@given(x=finite, y=finite, th=st.floats(-10, 10), ux=finite, uy=finite, d=st.floats(0.01, 0.5))
def test_the_map_moves_the_point_exactly_as_commanded(x, y, th, ux, uy, d):
    robot = unicycle(d=d)
    v, omega, saturated = rb.twist(robot, (ux, uy))
    state = np.array([[x, y, th]])
    rate = KinematicUnicycle(robot, None).rate(state, np.array([[v, omega]]), np.zeros((1, 2)))[0]
    xi_dot = rate[:2] + d * rate[2] * np.array([-np.sin(th), np.cos(th)])
    np.testing.assert_allclose(xi_dot, rb.heading_rotations(np.array([th]))[0] @ [ux, uy], rtol=1e-12, atol=1e-12)
    assert not saturated
    xi = rb.points(robot, state[:, :2], state[:, 2])
    np.testing.assert_allclose(rb.bodies(robot, xi, state[:, 2]), state[:, :2], rtol=0, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(u=st.lists(st.tuples(finite, finite), min_size=1, max_size=6), limit=st.floats(0.5, 20.0),
       vmax=st.one_of(st.none(), st.floats(0.05, 1.0)), wmax=st.one_of(st.none(), st.floats(0.1, 5.0)))
def test_saturation_keeps_the_curvature_and_says_when_it_acts(u, limit, vmax, wmax):
    robot = unicycle(wheel_radius=0.016, axle_length=0.11, max_wheel_speed=limit, max_linear_speed=vmax,
                     max_angular_speed=wmax)
    u = np.array(u)
    vw, saturated = rb.twists(robot, u)
    raw = np.column_stack([u[:, 0], u[:, 1] / robot.projection_distance])
    np.testing.assert_allclose(vw[:, 0] * raw[:, 1], vw[:, 1] * raw[:, 0], atol=1e-9)  # the same curvature
    assert np.all(np.abs(vw) <= np.abs(raw) + 1e-15)  # one factor <= 1 on both
    wheels = np.abs(rb.wheel_speeds(robot, vw)).max(axis=1)
    assert np.all(wheels <= limit * (1 + 1e-12))
    within = (np.abs(rb.wheel_speeds(robot, raw)).max(axis=1) <= limit) & (
        (vmax is None) | (np.abs(raw[:, 0]) <= (vmax or 0))) & ((wmax is None) | (np.abs(raw[:, 1]) <= (wmax or 0)))
    np.testing.assert_array_equal(saturated, ~within)
    np.testing.assert_array_equal(vw[~saturated], raw[~saturated])
    for row, out, sat in zip(u, vw, saturated):  # the agent's floats are the offline arrays, bit for bit
        assert rb.twist(robot, row) == (out[0], out[1], sat)
    assert np.all(rb.at_limit(robot, vw)[saturated])  # what a world can count from the commands
    passed, beyond = rb.driver_limit(robot, vw)  # a driver takes saturated commands as they are
    np.testing.assert_array_equal(passed, vw)
    assert not beyond.any()
    np.testing.assert_array_equal(rb.driver_limit(robot, raw)[1], saturated & (
        rb.saturation_ratio(raw[:, 0], raw[:, 1], robot.limits(), absolute=np.abs) > 1 + rb.LIMIT_TOLERANCE))


@pytest.mark.parametrize("omega", [0.0, 1e-9, 2.5, -7.0])
def test_the_arc_and_the_disturbance_integral_match_scipy(omega, pentagon):
    from scipy.integrate import solve_ivp

    robot = unicycle()
    dist = pentagon.scaled_disturbance()
    plant = KinematicUnicycle(robot, dist)
    state = np.column_stack([pentagon.q0, np.linspace(-3, 3, 5)])
    vw = np.column_stack([np.linspace(-0.5, 0.8, 5), omega * np.ones(5)])
    t0, t1 = 0.37, 0.87
    sol = solve_ivp(lambda t, x: plant.rate(x.reshape(5, 3), vw, dist.value(t)).ravel(), (t0, t1),
                    state.ravel(), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(plant.step(state, t0, t1, vw), sol.y[:, -1].reshape(5, 3), rtol=0, atol=1e-10)
    np.testing.assert_array_equal(arc_step(state, 0.0, vw), state)


def rotated_pentagon(alpha):
    """The unicycle pentagon with the whole world turned by alpha: points, headings, disturbance."""
    c, s = np.cos(alpha), np.sin(alpha)
    rot = np.array([[c, -s], [s, c]])
    data = copy.deepcopy(UNICYCLE)
    sc = scenario_from_dict(copy.deepcopy(UNICYCLE))
    for a, xi, th in zip(data["agents"], sc.q0, sc.headings0):
        a["initial"], a["initial_heading"] = (rot @ xi).tolist(), float(th + alpha)
    comps = []
    for comp in data["disturbance"]["components"]:
        k = "xy".index(comp["axis"])
        for axis, row in zip("xy", rot[:, k]):
            comps.append(dict(comp, axis=axis, amplitude=comp["amplitude"] * float(row)))
    data["disturbance"]["components"] = comps
    data["robot"]["heading_seed"] = None
    return scenario_from_dict(data), rot


@pytest.mark.parametrize("law", ["ppc", "robust_conventional"])
def test_turning_the_whole_world_changes_no_measurement_and_no_command(law):
    alpha = 1.234
    base = scenario_from_dict(copy.deepcopy(UNICYCLE)).with_overrides(law=law, duration=1.0)
    turned, rot = rotated_pentagon(alpha)
    turned = turned.with_overrides(law=law, duration=1.0)
    a, b = simulate(base), simulate(turned)
    np.testing.assert_allclose(b.q, a.q @ rot.T, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.heading, a.heading + alpha, rtol=0, atol=1e-9)
    # each agent's measurements R(theta_i)^T (xi_j - xi_i) at every sample, in both worlds
    i, j = base.formation.edge_index
    for traj in (a, b):
        traj.rel = np.einsum("tek,tekc->tec", traj.q[:, j] - traj.q[:, i], rb.heading_rotations(traj.heading[:, i]))
    np.testing.assert_allclose(b.rel, a.rel, rtol=0, atol=1e-9)


def test_the_unicycle_pentagon_reaches_the_right_shape_with_the_point_funnel_held():
    sc = load_scenario(CONFIG / "pentagon_unicycle.yaml").with_overrides(duration=8.0)
    s = summarize(simulate(sc))
    assert s["final_shape_error"] < 5e-3 and s["min_funnel_margin"] > 0 and s["funnel_violation_samples"] == 0
    assert s["robot"] == "unicycle" and s["saturated_steps"] == [0] * sc.n


def test_a_saturated_run_counts_its_steps_and_is_flagged(tmp_path):
    sc = load_scenario(CONFIG / "pentagon_unicycle.yaml").with_overrides(duration=0.2)
    data = dict(copy.deepcopy(UNICYCLE), robot=dict(UNICYCLE["robot"], preset="gritsbot"))
    slow = scenario_from_dict(copy.deepcopy(data)).with_overrides(duration=0.2)
    traj = simulate(slow)
    assert np.all(traj.saturated_steps > 0) and np.all(traj.saturated_steps <= slow.steps)
    assert robot_feasibility(slow).too_slow and robot_feasibility(sc).feasible
    (tmp_path / "slow.yaml").write_text(yaml.safe_dump(data))
    for cfg, code in ((CONFIG / "pentagon_unicycle.yaml", 0), (tmp_path / "slow.yaml", 1)):
        r = subprocess.run([sys.executable, str(ROOT / "scripts" / "check.py"), str(cfg)], capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == code and ("TOO FAST" in r.stdout) == (code == 1), r.stdout + r.stderr


def test_continuous_unicycles_move_their_points_as_the_points_do():
    """Unsaturated, xi' = u + delta exactly: the continuous unicycle points are the point run's."""
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(duration=2.0, rate_hz=100)
    uni = simulate(sc.with_overrides(robot_model="unicycle"))
    np.testing.assert_allclose(uni.q, simulate(sc).q, rtol=0, atol=2e-6)
    assert uni.heading.shape == (201, 5)


def test_single_integrators_step_through_the_plant_as_they_did_by_hand(pentagon):
    sc = pentagon.with_overrides(method="sampled", duration=0.3)
    ctrl, dist = FormationController(sc, sc.law, sc.dt), sc.scaled_disturbance()
    t = np.array([sample_time(k, sc.rate_hz) for k in range(sc.steps + 1)])
    delta, q = PeriodIntegrals(dist, t), [sc.q0]
    for k in range(sc.steps):
        q.append(plant_step(q[k], t[k], t[k + 1], ctrl.velocity(t[k], q[k])[0], dist, delta[k]))
    assert np.array_equal(simulate(sc).q, np.array(q))
    assert np.array_equal(simulate(sc, kinematic_plant(sc.robot, dist)).q, np.array(q))
    assert simulate(sc).heading is None and "saturated_steps" not in summarize(simulate(sc))


def test_headings_names_and_defaults():
    sc = load_scenario(CONFIG / "pentagon_unicycle.yaml")
    np.testing.assert_allclose(sc.robot.projection_distance, 0.05 * np.mean(sc.formation.d))
    assert sc.names == tuple(f"robot_{i}" for i in range(1, 6))
    pose = sc.initial_pose()
    assert isinstance(pose, Pose) and np.allclose(rb.points(sc.robot, pose.p, pose.heading), sc.q0, atol=1e-15)
    again = scenario_from_dict(copy.deepcopy(UNICYCLE))
    np.testing.assert_array_equal(again.headings0, sc.headings0)  # seeded
    data = copy.deepcopy(UNICYCLE)
    data["agents"][2].update(initial_heading=0.5, name="tb3_3")
    named = scenario_from_dict(data)
    assert named.names[2] == "tb3_3" and named.headings0[2] == 0.5
    np.testing.assert_array_equal(np.delete(named.headings0, 2), np.delete(sc.headings0, 2))
    burger = scenario_from_dict(dict(copy.deepcopy(UNICYCLE), robot=dict(model="unicycle", preset="turtlebot3_burger",
                                                                          max_linear_speed=0.2)))
    assert (burger.robot.max_linear_speed, burger.robot.max_angular_speed) == (0.2, 2.84)
    assert sc.with_overrides(robot_model="single_integrator").initial_pose().heading is None


def bad(path, value):
    data = copy.deepcopy(UNICYCLE)
    _set(path, value)(data)
    return data


BAD = {
    "d = 0": (bad(["robot", "projection_distance"], 0.0), "robot.projection_distance", "> 0"),
    "d < 0": (bad(["robot", "projection_distance"], -0.1), "robot.projection_distance", "> 0"),
    "zero wheel speed": (bad(["robot", "max_wheel_speed"], 0), "robot.max_wheel_speed", "> 0"),
    "negative linear limit": (bad(["robot", "max_linear_speed"], -1), "robot.max_linear_speed", "> 0"),
    "wheel limit without wheels": (bad(["robot", "max_wheel_speed"], 10.0), "robot.max_wheel_speed", "wheel_radius"),
    "unicycle in 3-D": (dict(yaml.safe_load((CONFIG / "tetrahedron.yaml").read_text()), robot={"model": "unicycle"}),
                        "robot.model", "planar"),
    "infinite heading": (bad(["agents", 1, "initial_heading"], float("inf")), "agents[1].initial_heading", "finite"),
    "NaN heading": (bad(["agents", 1, "initial_heading"], float("nan")), "agents[1].initial_heading", "finite"),
    "heading of a point": (dict(copy.deepcopy(PENTAGON), agents=[dict(a, initial_heading=0.0) for a in PENTAGON["agents"]]),
                           "agents[0].initial_heading", "only a unicycle"),
    "unknown model": (bad(["robot", "model"], "tricycle"), "robot.model", "must be one of"),
    "unknown preset": (bad(["robot", "preset"], "roomba"), "robot.preset", "must be one of"),
    "bad name": (bad(["agents", 0, "name"], "tb3-1"), "agents[0].name", "ROS name"),
    "same name": (bad(["agents", 3, "name"], "robot_1"), "agents[3].name", "agent 1"),
    "unknown plant": (bad(["plant"], "gazebo"), "plant", "must be one of"),
    "mujoco in continuous time": (dict(copy.deepcopy(UNICYCLE), plant="mujoco",
                                       simulation=dict(UNICYCLE["simulation"], method="continuous")), "plant", "sampled"),
    "physics step not dividing": (dict(copy.deepcopy(UNICYCLE), plant="mujoco", mujoco={"timestep": 0.0003}),
                                  "mujoco.timestep", "whole number"),
    "negative mass": (dict(copy.deepcopy(UNICYCLE), mujoco={"chassis_mass": -1}), "mujoco.chassis_mass", "> 0"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_robot_input_is_one_scenario_error(case):
    data, field, problem = BAD[case]
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data)
    assert err.value.field == field and problem in err.value.problem, str(err.value)


@pytest.mark.parametrize("args, field", [(["--projection-distance", "-1"], "robot.projection_distance"),
                                         (["--robot", "unicycle", "--plant", "mujoco"], "plant")])
def test_bad_robot_options_exit_2_with_one_line(args, field, tmp_path):
    cfg = CONFIG / ("pentagon_unicycle.yaml" if "--projection-distance" in args else "pentagon.yaml")
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "simulate.py"), str(cfg), *args, "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stdout == "" and r.stderr.count("\n") == 1 and field in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_check_analyzes_a_mujoco_unicycle_scenario_at_its_rate():
    """The sampled-data feasibility takes its nominal path from the kinematic points."""
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "check.py"), str(CONFIG / "pentagon_unicycle_mujoco.yaml"),
                        "--rate", "1000"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "FEASIBLE" in r.stdout and "robot: unicycle" in r.stdout, r.stdout + r.stderr


def test_a_robot_names_its_first_inconsistency_for_every_caller():
    """core/robots.Robot.problem: what the scenario's loader and the agent node refuse."""
    assert unicycle().problem(2) is None and rb.Robot().problem(3) is None
    assert unicycle().problem(3)[0] == "model"
    assert unicycle(d=0.0).problem(2)[0] == "projection_distance"
    assert unicycle(max_wheel_speed=10.0, wheel_radius=0.016).problem(2) == (
        "max_wheel_speed", "needs wheel_radius and axle_length")
