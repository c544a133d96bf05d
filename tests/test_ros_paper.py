"""The paper's claims through the real ROS system, for the full durations, with the
sampled-data-aware law, which makes the paper's guarantees hold in the sampled system.

130 s of simulated time at 1 kHz. The headline run (the pentagon at the paper's disturbance)
runs its agents grouped in one process (GROUPED agent nodes, each its own node and topics,
beside the world's process): the same trajectories as one process per agent
(tests/test_scale.py). The others run every node in one process (`single_process`, the same
nodes and topics, equal to the offline oracle in tests/test_single_process.py), faster than
grouped. One process per agent is what tests/test_ros_system.py runs. The runs of the tests
selected are made two at a time before the first of them (ros_helpers.prefetch): each keeps
about one of the machine's 2 cores busy."""
import numpy as np
import pytest

from conftest import selected_here
from ppc_formation_ros.core.feasibility import analyze
from ros_helpers import prefetch, ros_run

pytestmark = [pytest.mark.ros, pytest.mark.slow]
GROUPED = 5
PAPER = dict(rate_hz=1000.0, duration=20.0)
ONE = dict(single_process=True)


def _specs(name: str):
    """The (config, ros_run arguments) of the test named `name`, its parameter included."""
    base, _, param = name.partition("[")
    scale = float(param.rstrip("]")) if param else None
    if base == "test_pentagon_ppc_20s_at_1khz_through_ros":
        layout = dict(agents_per_process=GROUPED) if scale == 1.0 else ONE
        return "pentagon.yaml", dict(disturbance_scale=scale, **PAPER, **layout)
    if base == "test_pentagon_robust_conventional_20s_through_ros_reaches_the_wrong_shape":
        return "pentagon.yaml", dict(controller="robust_conventional", disturbance_scale=scale, **PAPER, **ONE)
    if base == "test_tetrahedron_full_run_through_ros":
        return "tetrahedron.yaml", dict(rate_hz=1000.0, frame_seed=5, **ONE)
    return "maneuver.yaml", dict(rate_hz=1000.0, frame_seed=6, **ONE)


@pytest.fixture(scope="module")
def runs(request, tmp_path_factory):
    root = tmp_path_factory.mktemp("ros_paper")
    mine = selected_here(request)
    prefetch(root, [_specs(name) for name in mine])
    return root


def _run(runs, request):
    config, kw = _specs(request.node.name)
    return ros_run(runs, config, **kw)


@pytest.mark.parametrize("scale", [1.0, 2.0, 4.0])
def test_pentagon_ppc_20s_at_1khz_through_ros(runs, request, scale, pentagon):
    sc, s, z = _run(runs, request)
    assert s["duration_s"] == 20.0 and s["steps"] == 20000
    assert np.all(np.isfinite(z["q"]))
    assert s["final_shape_error"] < 0.01
    rep = analyze(pentagon.with_overrides(disturbance_scale=scale), 1000.0)
    if scale < 4.0:
        assert s["min_funnel_margin"] > 0 and rep.funnel_feasible
    else:  # flagged before the run, and the violations it then sees are counted
        assert not rep.funnel_feasible
        assert s["funnel_violation_samples"] > 0 and s["funnel_exit_events"] > 0


@pytest.mark.parametrize("scale", [2.0, 4.0])
def test_pentagon_robust_conventional_20s_through_ros_reaches_the_wrong_shape(runs, request, scale):
    sc, s, z = _run(runs, request)
    assert s["final_shape_error"] > 0.5


def test_tetrahedron_full_run_through_ros(runs, request):
    sc, s, z = _run(runs, request)
    assert s["duration_s"] == 10.0 and np.all(np.isfinite(z["q"]))
    assert s["min_funnel_margin"] > 0


def test_maneuver_full_run_through_ros(runs, request, maneuver):
    sc, s, z = _run(runs, request)
    assert s["duration_s"] == 20.0 and np.all(np.isfinite(z["q"]))
    c = z["q"].mean(axis=1)
    v_d = np.array([maneuver.v_d.value(t) for t in z["t"][:-1]])
    np.testing.assert_allclose(np.diff(c, axis=0), 1e-3 * v_d, atol=1e-9, rtol=0)
    assert s["max_centroid_velocity_error"] < 1e-6
