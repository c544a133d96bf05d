"""The paper's §6 results, reproduced by the continuous method (the ground truth).

Expected values are the ones measured independently in shared/notes/sampled_data.md §1.
"""
import numpy as np
import pytest

from ppc_formation_ros.core.metrics import summarize
from ppc_formation_ros.core.simulate import simulate


@pytest.mark.parametrize("scale", [1.0, 2.0, 4.0])
def test_pentagon_ppc_keeps_the_right_shape_inside_the_funnel(pentagon, scale):
    s = summarize(simulate(pentagon.with_overrides(law="ppc", disturbance_scale=scale)))
    assert s["final_shape_error"] < 0.01
    assert s["min_funnel_margin"] > 0
    assert s["funnel_violation_samples"] == 0


def test_pentagon_robust_conventional_at_scale_1_reaches_the_right_shape(pentagon):
    s = summarize(simulate(pentagon.with_overrides(law="robust_conventional", disturbance_scale=1.0)))
    assert s["final_shape_error"] < 0.05


@pytest.mark.parametrize("scale", [2.0, 4.0])
def test_pentagon_robust_conventional_at_scales_2_and_4_reaches_a_wrong_shape(pentagon, scale):
    s = summarize(simulate(pentagon.with_overrides(law="robust_conventional", disturbance_scale=scale)))
    assert s["final_shape_error"] > 0.5  # the flipped (ambiguous) pentagon ...
    assert s["final_max_abs_edge_error"] < 0.01  # ... although every edge has its length


def test_pentagon_conventional_without_disturbance_reaches_the_right_shape(pentagon):
    s = summarize(simulate(pentagon.with_overrides(law="conventional", disturbance_scale=0.0)))
    assert s["final_shape_error"] < 0.01


def test_tetrahedron_stays_in_its_funnel_and_converges(tetrahedron):
    s = summarize(simulate(tetrahedron))
    assert s["min_funnel_margin"] > 0
    assert s["final_max_abs_edge_error"] < 0.01
    assert s["dimension"] == 3


def test_maneuver_centroid_moves_with_v_d_inside_the_funnel(maneuver):
    traj = simulate(maneuver)
    s = summarize(traj)
    assert s["max_centroid_velocity_error"] < 1e-6
    assert s["min_funnel_margin"] > 0
    # and the centroid really travelled the circle: its velocity is v_d, not zero
    assert np.max(np.linalg.norm(traj.centroid_velocity, axis=1)) > 0.99
