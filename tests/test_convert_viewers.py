"""The converters behind the viewers and teleop (no ROS processes): margin colours, header stamps
read from raw CDR, and the validation of teleop Twists."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from rclpy.serialization import serialize_message

from ppc_formation_msgs_py import convert


def test_margin_colours_run_from_green_inside_to_magenta_outside():
    rgba = convert.margin_rgba([0.6, 0.5, 0.25, 0.01, 0.0, -0.3, float("nan")])
    np.testing.assert_allclose(rgba[0], [0, 1, 0, 1])  # at or beyond the funnel's centre: green
    np.testing.assert_allclose(rgba[1], [0, 1, 0, 1])
    np.testing.assert_allclose(rgba[2], [1, 1, 0, 1])  # half way: yellow
    assert rgba[3][0] == 1 and rgba[3][1] < 0.05  # at the bound: red
    for k in (4, 5, 6):  # outside, on the bound, or unknown: magenta
        np.testing.assert_allclose(rgba[k], [1, 0, 1, 1])
    ramp = convert.margin_rgba(np.linspace(0.001, 0.5, 50))
    assert np.all(np.diff(ramp[:, 1] - ramp[:, 0]) > 0)  # greener, less red, the further inside


@pytest.mark.parametrize("t", [0.0, 1.5, 123.000000001, 4e6])
def test_stamps_read_from_raw_cdr_equal_the_header(t):
    stamp = convert.time_to_stamp(t)
    for msg in (convert.poses_to_msg(stamp, "world", np.zeros((2, 2)), [np.eye(2)] * 2),
                convert.edges_to_msg(stamp, "agent_1", [2], [0.1], [-0.2], [0.3], [0.25]),
                convert.vector_to_twist(stamp, "agent_1", [1.0, 2.0])):
        assert convert.stamp_ns_from_cdr(serialize_message(msg)) == convert.stamp_to_ns(stamp)
    with pytest.raises(ValueError):
        convert.stamp_ns_from_cdr(b"\x00\x01\x00")


def _twist(x, y, z=0.0):
    msg = Twist()
    msg.linear.x, msg.linear.y, msg.linear.z = x, y, z
    msg.angular.z = 0.7  # ignored
    return msg


def test_teleop_twists_are_validated():
    np.testing.assert_array_equal(convert.twist_to_velocity(_twist(0.3, -0.4), 2, 2.0), [0.3, -0.4])
    np.testing.assert_array_equal(convert.twist_to_velocity(_twist(0.3, -0.4, 0.5), 3, 2.0), [0.3, -0.4, 0.5])
    for msg, m, needle in ((_twist(math.nan, 0.0), 2, "non-finite"), (_twist(0.0, math.inf), 3, "non-finite"),
                           (_twist(3.0, 0.0), 2, "exceeds"), (_twist(0.0, 0.0, 0.1), 2, "linear.z")):
        with pytest.raises(ValueError, match=needle):
            convert.twist_to_velocity(msg, m, 2.0)
