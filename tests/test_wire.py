"""The hot topics' raw CDR (ppc_formation_msgs_py/raw.py): the bytes equal rclpy's
serialize_message of the equivalent message, rosbags decodes them, and every malformed
variant a rogue node could publish is refused with its reason."""
import numpy as np
import pytest
from geometry_msgs.msg import TwistStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2, PointField

from ppc_formation_msgs_py import convert, raw

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def assert_standard(mine: bytes, msg, typename: str):
    """Our bytes are rosbags' serialization of `msg` exactly (zero padding), and rclpy's
    serialize_message except where rclpy leaves its buffer's garbage in the padding."""
    theirs = serialize_message(msg)
    reference = bytes(TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(theirs, typename), typename))
    assert mine == reference
    assert len(mine) == len(theirs)
    assert all(a == b or a == 0 for a, b in zip(mine, theirs))
    assert raw.zero_padding(msg) == mine
finite = st.floats(-1e6, 1e6, allow_nan=False)
stamps = st.integers(0, 10**12)


@settings(max_examples=50, deadline=None)
@given(ns=stamps, m=st.sampled_from([2, 3]), deg=st.integers(1, 8), agent=st.integers(1, 200), data=st.data())
def test_neighbors_bytes_equal_serialize_message_and_decode_with_rosbags(ns, m, deg, agent, data):
    ids = data.draw(st.lists(st.integers(1, 500), min_size=deg, max_size=deg, unique=True))
    rel = np.array(data.draw(st.lists(st.lists(finite, min_size=m, max_size=m), min_size=deg, max_size=deg)))
    frame = f"agent_{agent}"
    codec = raw.NeighborsCodec(frame, ids, m)
    mine = codec.encode(ns, rel)
    assert_standard(mine, convert.neighbors_to_msg(convert.ns_to_stamp(ns), frame, ids, rel), "sensor_msgs/msg/PointCloud2")
    msg = TYPESTORE.deserialize_cdr(mine, "sensor_msgs/msg/PointCloud2")
    assert msg.header.frame_id == frame and msg.width == deg
    assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == ns
    got_ns, rows = codec.decode(mine)
    assert got_ns == ns
    np.testing.assert_array_equal(np.array(rows), rel)


@settings(max_examples=50, deadline=None)
@given(ns=stamps, m=st.sampled_from([2, 3]), v=st.lists(finite, min_size=3, max_size=3), agent=st.integers(1, 200))
def test_twist_bytes_equal_serialize_message_and_decode_with_rosbags(ns, m, v, agent):
    frame = f"agent_{agent}"
    vec = v[:m]
    codec = raw.TwistCodec(frame, m)
    mine = codec.encode(ns, vec)
    assert_standard(mine, convert.vector_to_twist(convert.ns_to_stamp(ns), frame, vec), "geometry_msgs/msg/TwistStamped")
    msg = TYPESTORE.deserialize_cdr(mine, "geometry_msgs/msg/TwistStamped")
    assert [msg.twist.linear.x, msg.twist.linear.y][:m] == vec[:2]
    got_ns, u = codec.decode(mine)
    assert got_ns == ns and list(u) == vec


@settings(max_examples=30, deadline=None)
@given(angle=st.floats(-4.0 * np.pi, 4.0 * np.pi, allow_nan=False))
def test_planar_rotations_and_quaternions_in_closed_form_agree_with_scipy(angle):
    """2-D frames skip scipy's Rotation (slow to import at a node's start): the same rotation,
    as scipy gives it, both ways."""
    from geometry_msgs.msg import Quaternion
    from scipy.spatial.transform import Rotation

    c, s = np.cos(angle), np.sin(angle)
    r = np.array([[c, -s], [s, c]])
    q = convert.rotation_to_quaternion(r)
    r3 = np.eye(3)
    r3[:2, :2] = r
    ref = Rotation.from_matrix(r3).as_quat()
    assert q[3] >= 0 and np.allclose(np.abs(np.dot(q, ref)), 1.0, atol=1e-12)  # q = ±ref
    back = convert.quaternion_to_rotation(Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]), 2)
    assert np.allclose(back, r, atol=1e-12)
    flipped = Quaternion(x=-ref[0], y=-ref[1], z=-ref[2], w=-ref[3])  # the same rotation
    assert np.allclose(convert.quaternion_to_rotation(flipped, 2), r, atol=1e-12)


@given(ns=stamps, n=st.integers(1, 60), m=st.sampled_from([2, 3]), seed=st.integers(0, 1000))
def test_poses_and_clock_bytes_equal_serialize_message(ns, n, m, seed):
    from ppc_formation_ros.core.rotations import draw_rotations

    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, m))
    rots = draw_rotations(n, m, seed)
    quats = [convert.rotation_to_quaternion(r) for r in rots]
    mine = raw.PosesCodec("world", quats).encode(ns, q)
    assert_standard(mine, convert.poses_to_msg(convert.ns_to_stamp(ns), "world", q, rots), "geometry_msgs/msg/PoseArray")
    got_ns, got_q, got_r = raw.decode_poses(mine, n, m, "world")
    assert got_ns == ns
    np.testing.assert_array_equal(got_q, q)
    np.testing.assert_allclose(got_r, rots, atol=1e-12)
    assert raw.clock_bytes(ns) == serialize_message(Clock(clock=convert.ns_to_stamp(ns)))
    assert TYPESTORE.deserialize_cdr(mine, "geometry_msgs/msg/PoseArray").poses[n - 1].position.x == q[n - 1, 0]


@settings(max_examples=30, deadline=None)
@given(ns=stamps, n=st.integers(1, 30), m=st.sampled_from([2, 3]), seed=st.integers(0, 1000), data=st.data())
def test_one_pose_read_in_place_equals_the_decoded_message(ns, n, m, seed, data):
    """The leader reads only its own pose (raw.PosesCodec.decode_pose): the same numbers as the
    full decoder, from our bytes and from rclpy's; what the full decoder refuses, it refuses."""
    from ppc_formation_ros.core.rotations import draw_rotations

    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, m))
    rots = draw_rotations(n, m, seed)
    quats = [convert.rotation_to_quaternion(r) for r in rots]
    reader = raw.PosesCodec("world", [(0.0, 0.0, 0.0, 1.0)] * n)  # the layout only, as the leader builds it
    i = data.draw(st.integers(0, n - 1))
    for wire in (raw.PosesCodec("world", quats).encode(ns, q),
                 serialize_message(convert.poses_to_msg(convert.ns_to_stamp(ns), "world", q, rots))):
        got_ns, pos, quat = reader.decode_pose(wire, i)
        assert got_ns == ns and list(pos[:m]) == list(q[i]) and quat == tuple(quats[i])
        np.testing.assert_allclose(convert.quaternion_to_rotation(convert.poses_to_msg(
            convert.ns_to_stamp(ns), "world", q, rots).poses[i].orientation, m), rots[i], atol=1e-12)
    bad_q = q.copy()
    bad_q[i, 0] = np.nan
    other = q.copy()
    other[(i + 1) % n, 0] = np.inf
    cases = ((raw.PosesCodec("world", quats).encode(ns, bad_q), "non_finite"),
             (raw.PosesCodec("map", quats).encode(ns, q), "frame_id"),
             (raw.PosesCodec("world", quats + [(0.0, 0.0, 0.0, 1.0)]).encode(ns, np.vstack([q, q[:1]])), "size"),
             (raw.PosesCodec("world", quats).encode(ns, q)[:-9], "malformed"))
    for wire, reason in cases:
        with pytest.raises(raw.Invalid) as err:
            reader.decode_pose(wire, i)
        assert err.value.reason == reason
    if n > 1:  # another robot's broken pose does not stop the leader's
        assert reader.decode_pose(raw.PosesCodec("world", quats).encode(ns, other), i)[1][:m] == tuple(q[i])


def _cloud(fields, records, frame="agent_2", stamp=0):
    return serialize_message(convert._cloud(convert.ns_to_stamp(stamp), frame, fields, records))


def _neighbors(ids, rel, frame="agent_2", stamp=0):
    return serialize_message(convert.neighbors_to_msg(convert.ns_to_stamp(stamp), frame, ids, np.asarray(rel)))


CODEC = raw.NeighborsCodec("agent_2", [1, 3, 4], 2)
GOOD = _neighbors([1, 3, 4], [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])


def _float32_cloud():
    msg = PointCloud2()
    msg.header.frame_id = "agent_2"
    msg.height, msg.width, msg.point_step, msg.row_step = 1, 3, 16, 48
    msg.fields = [PointField(name=c, offset=4 * k, datatype=PointField.FLOAT32, count=1) for k, c in enumerate("xyz")]
    msg.fields.append(PointField(name="id", offset=12, datatype=PointField.UINT32, count=1))
    msg.data = bytes(48)
    return serialize_message(msg)


@pytest.mark.parametrize("data,reason", [
    (GOOD[:-7], "malformed"),  # truncated
    (GOOD[:40], "malformed"),
    (b"\x00\x01\x00\x00" + b"\xff" * 9, "malformed"),  # garbage
    (_float32_cloud(), "layout"),  # wrong field types
    (_neighbors([1, 3, 4], [[1.0, 0.0]] * 3, frame="agent_9"), "frame_id"),
    (_neighbors([], np.zeros((0, 2))), "empty"),
    (_neighbors([1, 3, 5], [[1.0, 0.0]] * 3), "neighbor_ids"),  # an unknown id
    (_neighbors([1, 3, 3], [[1.0, 0.0]] * 3), "neighbor_ids"),  # one twice, one missing
    (_neighbors([1, 3], [[1.0, 0.0]] * 2), "neighbor_ids"),  # too few
    (_neighbors([1, 3, 4], [[np.nan, 0.0], [0.0, 1.0], [1.0, 1.0]]), "non_finite"),
    (_neighbors([1, 3, 4], [[np.inf, 0.0], [0.0, 1.0], [1.0, 1.0]]), "non_finite"),
])
def test_every_malformed_measurement_is_refused_with_its_reason(data, reason):
    with pytest.raises(raw.Invalid) as err:
        CODEC.decode(data)
    assert err.value.reason == reason and reason in raw.REASONS


def test_bytes_delivered_padded_to_four_still_take_the_fast_path():
    """DDS between processes delivers a PointCloud2 rounded up to a multiple of 4 bytes (seen:
    221 sent, 224 received): the codec must still recognize its own layout."""
    codec = raw.NeighborsCodec("agent_2", [1, 3, 4], 2)
    data = codec.encode(9, np.ones((3, 2)))
    assert len(data) % 4 and codec.cloud.template.matches(data + b"\x00" * (-len(data) % 4))


def test_a_permuted_measurement_is_reordered_not_refused():
    ns, rows = CODEC.decode(_neighbors([4, 1, 3], [[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]], stamp=5))
    assert ns == 5 and rows == [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]


def test_malformed_commands_are_refused():
    codec = raw.TwistCodec("agent_2", 2)
    good = codec.encode(7, [1.0, 2.0])
    for data, reason in ((good[:-3], "malformed"), (raw.TwistCodec("agent_3", 2).encode(7, [1.0, 2.0]), "frame_id"),
                         (codec.encode(7, [np.nan, 2.0]), "non_finite")):
        with pytest.raises(raw.Invalid) as err:
            codec.decode(data)
        assert err.value.reason == reason
    twist = TwistStamped()
    twist.header.frame_id = "agent_2"
    twist.twist.angular.z = 3.0  # not part of the convention: ignored, never applied
    assert list(codec.decode(serialize_message(twist))[1]) == [0.0, 0.0]


@pytest.mark.parametrize("ns,newest,now,reason", [
    (1_500_000, -1, 10_000_000, "stamp_grid"),  # between samples of 1 kHz? no: 1.5 ms is not k/1000 s
    (2_000_000, 3_000_000, 10_000_000, "stamp_past"),
    (3_000_000, 3_000_000, 10_000_000, "stamp_past"),  # a duplicate
    (900_000_000, -1, 10_000_000, "stamp_future"),
])
def test_stamps_must_be_current_samples_of_the_run(ns, newest, now, reason):
    with pytest.raises(raw.Invalid) as err:
        raw.check_stamp(ns, 1000.0, newest, now, 20_000_000)
    assert err.value.reason == reason


def test_a_good_stamp_gives_its_step_and_no_clock_skips_the_future_check():
    assert raw.check_stamp(4_000_000, 1000.0, 3_000_000, 10_000_000, 20_000_000) == 4
    assert raw.check_stamp(900_000_000, 1000.0, -1, 0, 20_000_000) == 900
