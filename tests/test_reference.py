"""The teleop reference's slew (acceleration) limit."""
import numpy as np

from ppc_formation_ros.core.reference import slew_limit


def test_slew_limit_moves_at_most_the_allowed_step():
    np.testing.assert_allclose(slew_limit([0.0, 0.0], [0.3, 0.4], 1.0), [0.3, 0.4])  # within reach
    np.testing.assert_allclose(slew_limit([0.0, 0.0], [3.0, 4.0], 0.5), [0.3, 0.4])  # along the way
    np.testing.assert_allclose(slew_limit([1.0, 1.0], [1.0, 1.0], 0.0), [1.0, 1.0])
