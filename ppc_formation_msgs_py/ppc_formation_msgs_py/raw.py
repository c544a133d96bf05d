"""The hot topics as raw CDR bytes: encoders and validating decoders (docs/conventions.md "Wire").

rclpy's `Publisher.publish(bytes)` sends pre-serialized CDR unchanged, and a subscription
created with `raw=True` hands its callback the bytes. Building a message object, then
serializing it, costs several times what the control law does (docs/performance.md), so the
world, the agents and the leader exchange bytes built here.

The bytes are `rclpy.serialization.serialize_message` of the equivalent message with every CDR
padding byte zero: rclpy leaves whatever was in its buffer there (two processes serialize the
same message with different padding), so we zero it, which makes our bytes
deterministic and equal, byte for byte, to rosbags' serializer (tests/test_wire.py checks both,
and that rosbags decodes them). Each codec serializes one prototype message with rclpy at
construction, zeroes its padding, and then only patches the fields that change (the stamp, the
point data, the vector). Everything before, between and after is the prototype's, so the layout
(frame id, PointField list, sizes, flags) can never drift from the standard one.

Decoding is validation: a message whose bytes match the prototype's fixed parts is read in a
few microseconds; anything else is deserialized with rclpy and classified, and a message that
is not what the topic's convention says raises `Invalid` with one of `REASONS`.
"""
from __future__ import annotations

import itertools
import math
import struct

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped, Twist, TwistStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2

from . import convert

#: Why a message was dropped. Every node counts drops per reason (summary.json `dropped_messages`).
REASONS = {
    "malformed": "the bytes do not deserialize as the topic's type (truncated or garbage)",
    "layout": "wrong PointCloud2 fields, types, point size or flags for the topic",
    "frame_id": "the header's frame_id is not the topic's frame",
    "empty": "a measurement with no points",
    "neighbor_ids": "the ids are not exactly the agent's neighbours, each once",
    "non_finite": "a NaN or infinite number",
    "stamp_past": "a stamp older than the current step",
    "stamp_future": "a stamp ahead of the run's clock",
    "stamp_grid": "a stamp that is not a sample time k / rate of the run",
    "size": "the wrong number of poses for the formation",
    "implausible": "a neighbour beyond the edge's sensing radius or inside its collision radius",
    "untrusted": "the topic has a writer of an unexpected node (nodes/trust.py)",
    "not_unicycle": "a unicycle's command with linear.y, linear.z, angular.x or angular.y not zero",
    "stale": "a pose older than the newest of the run's clock by more than the bridge allows",
}

_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time right after the 4-byte encapsulation header
_STAMP_AT = 4
_NS = 1_000_000_000


class Invalid(ValueError):
    """A message that must be dropped; `reason` is a key of REASONS."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail or REASONS[reason]}")
        self.reason = reason


def _stamp_bytes(ns: int) -> bytes:
    return _STAMP.pack(ns // _NS, ns % _NS)


def stamp_ns(data: bytes) -> int:
    """The header stamp of any of our stamped messages' bytes (it leads the CDR body)."""
    sec, nsec = _STAMP.unpack_from(data, _STAMP_AT)
    return sec * _NS + nsec


_SIZES = {"boolean": 1, "octet": 1, "char": 1, "uint8": 1, "int8": 1, "int16": 2, "uint16": 2, "int32": 4,
          "uint32": 4, "float": 4, "int64": 8, "uint64": 8, "double": 8}


def zero_padding(msg) -> bytes:
    """serialize_message(msg) with its CDR alignment padding set to zero (XCDR1, little endian:
    each primitive aligned to its size, at most 8, counted from the end of the 4-byte
    encapsulation header; strings and sequences lead with a uint32)."""
    from rosidl_parser.definition import (AbstractNestedType, AbstractSequence, AbstractString, BasicType,
                                          NamespacedType)

    data = bytearray(serialize_message(msg))
    keep = bytearray(len(data))
    keep[:4] = b"\x01" * 4

    def mark(pos, size, align):
        pos += (-(pos - 4)) % align
        keep[pos:pos + size] = b"\x01" * size
        return pos + size

    def walk(value, slot_type, pos):
        if isinstance(slot_type, BasicType):
            size = _SIZES[slot_type.typename]
            return mark(pos, size, size)
        if isinstance(slot_type, AbstractString):
            return mark(pos, 4 + len(value.encode()) + 1, 4)
        if isinstance(slot_type, NamespacedType):
            for name, sub in zip(value.__slots__, value.SLOT_TYPES):
                pos = walk(getattr(value, name), sub, pos)
            return pos
        if isinstance(slot_type, AbstractNestedType):
            if isinstance(slot_type, AbstractSequence):  # a fixed-size array has no count
                pos = mark(pos, 4, 4)
            inner = slot_type.value_type
            if isinstance(inner, BasicType) and len(value):
                size = _SIZES[inner.typename]
                return mark(pos, size * len(value), size)
            for item in value:
                pos = walk(item, inner, pos)
            return pos
        raise TypeError(f"no CDR layout for {slot_type!r}")

    end = 4
    for name, sub in zip(msg.__slots__, msg.SLOT_TYPES):
        end = walk(getattr(msg, name), sub, end)
    if end != len(data):
        raise RuntimeError(f"CDR layout of {type(msg).__name__}: {end} bytes walked, {len(data)} serialized")
    return bytes(b if k else 0 for b, k in zip(data, keep))


class _Template:
    """A prototype's bytes split around one patched region [start, end) after the stamp."""

    def __init__(self, proto: bytes, start: int, end: int):
        self.proto, self.start, self.end = proto, start, end
        self.head = proto[:_STAMP_AT]
        self.middle = proto[_STAMP_AT + _STAMP.size:start]
        self.tail = proto[end:]

    def build(self, ns: int, payload: bytes) -> bytes:
        return b"".join((self.head, _stamp_bytes(ns), self.middle, payload, self.tail))

    def matches(self, data: bytes) -> bool:
        """The same bytes everywhere but the stamp and the patched region. DDS may deliver up to
        3 more bytes (the payload rounded up to a multiple of 4): they are not part of it."""
        p, s, e = self.proto, self.start, self.end
        return (0 <= len(data) - len(p) < 4 and data[:_STAMP_AT] == self.head
                and data[_STAMP_AT + _STAMP.size:s] == self.middle and data[e:len(p)] == self.tail)


# ------------------------------------------------------------------------------ point clouds

class CloudCodec:
    """A PointCloud2 with a fixed frame, fixed fields (convert.NEIGHBOR_FIELDS or EDGE_FIELDS)
    and a fixed number of points, as bytes."""

    def __init__(self, frame: str, fields, count: int):
        self.frame, self.fields, self.count = frame, fields, count
        self.dtype = convert._dtype(fields)
        proto = zero_padding(convert._cloud(convert.ns_to_stamp(0), frame, fields, np.zeros(count, dtype=self.dtype)))
        size = self.dtype.itemsize * count
        end = len(proto) - 1  # the data are followed only by is_dense (one byte)
        start = end - size
        if proto[start - 4:start] != struct.pack("<I", size):
            raise RuntimeError("unexpected PointCloud2 CDR layout")  # the standard type changed
        self.template = _Template(proto, start, end)
        self.records = np.zeros(count, dtype=self.dtype)

    def encode(self, ns: int, records: np.ndarray) -> bytes:
        return self.template.build(ns, np.ascontiguousarray(records, dtype=self.dtype).tobytes())

    def decode(self, data: bytes) -> tuple[int, np.ndarray]:
        """(stamp ns, structured records) of a cloud with exactly this codec's layout, frame and
        point count, else Invalid (malformed, layout, frame_id, empty or neighbor_ids)."""
        if self.template.matches(data):
            return stamp_ns(data), np.frombuffer(data, dtype=self.dtype, count=self.count,
                                                 offset=self.template.start)
        msg = _deserialize(data, PointCloud2)
        if msg.header.frame_id != self.frame:
            raise Invalid("frame_id", f"frame_id {msg.header.frame_id!r}, expected {self.frame!r}")
        if msg.width * msg.height == 0:
            raise Invalid("empty")
        try:
            rec = convert._records(msg, self.fields)
        except ValueError as err:
            raise Invalid("layout", str(err)) from None
        if len(rec) != self.count:
            raise Invalid("neighbor_ids", f"{len(rec)} points, expected {self.count}")
        return convert.stamp_to_ns(msg.header.stamp), rec  # a valid layout we did not build (never seen)


def check_neighbor_ids(ids, expected) -> None:
    """Invalid (neighbor_ids) unless `ids` are exactly the `expected` neighbours, each once, in
    any order (a measurement's points, an agent's edge view)."""
    if sorted(ids) != sorted(expected):
        raise Invalid("neighbor_ids", f"ids {list(ids)}, expected {list(expected)}")


class NeighborsCodec:
    """/agent_<i>/neighbors: one point per neighbour j with x, y, z = R_i^T (q_j - q_i), id = j."""

    def __init__(self, frame: str, neighbors, m: int):
        self.m = m
        self.ids = tuple(int(j) for j in neighbors)
        self.cloud = CloudCodec(frame, convert.NEIGHBOR_FIELDS, len(self.ids))
        self._values = struct.Struct("<" + "dddI" * len(self.ids))
        self._order = {j: k for k, j in enumerate(self.ids)}

    def encode(self, ns: int, relative) -> bytes:
        """`relative`: (deg, m) rows, an array or nested lists (the world passes lists: one
        struct.pack is several times cheaper than filling a structured array per message)."""
        pad = (0.0,) * (3 - self.m)
        values = []
        for row, j in zip(relative.tolist() if isinstance(relative, np.ndarray) else relative, self.ids):
            values.extend(row)
            values.extend(pad)
            values.append(j)
        return self.cloud.template.build(ns, self._values.pack(*values))

    def decode(self, data: bytes) -> tuple[int, list[list[float]]]:
        """(stamp ns, rows) with rows[k] = the m coordinates of neighbour self.ids[k], as floats.
        Raises Invalid for anything but exactly the neighbours, each once, all finite."""
        if self.cloud.template.matches(data):  # the fast path: our own layout, read as floats
            ns = stamp_ns(data)
            v = self._values.unpack_from(data, self.cloud.template.start)
            ids = v[3::4]
            rows = [list(v[4 * k: 4 * k + self.m]) for k in range(len(ids))]
        else:
            ns, rec = self.cloud.decode(data)
            ids = tuple(int(x) for x in rec["id"])
            rows = [[float(rec[name][k]) for name in "xyz"[: self.m]] for k in range(len(ids))]
        if ids != self.ids:
            check_neighbor_ids(ids, self.ids)
            ordered = [None] * len(ids)
            for j, row in zip(ids, rows):
                ordered[self._order[j]] = row
            rows = ordered
        if not all(map(math.isfinite, itertools.chain.from_iterable(rows))):
            raise Invalid("non_finite")
        return ns, rows


# ------------------------------------------------------------------------------------ twists

class TwistCodec:
    """TwistStamped with a fixed frame: `linear` carries the vector; angular is zero when we
    encode and ignored when we decode (it is never applied). In 2D, linear.z is ignored."""

    _VEC = struct.Struct("<3d")

    def __init__(self, frame: str, m: int):
        self.frame, self.m = frame, m
        proto = zero_padding(convert.vector_to_twist(convert.ns_to_stamp(0), frame, [0.0] * 3))
        start = len(proto) - 48  # linear then angular, 3 float64 each, at the end
        self.template = _Template(proto, start, start + 24)

    def encode(self, ns: int, v) -> bytes:
        x, y = float(v[0]), float(v[1])
        z = float(v[2]) if len(v) > 2 else 0.0
        return self.template.build(ns, self._VEC.pack(x, y, z))

    def decode(self, data: bytes) -> tuple[int, tuple[float, ...]]:
        """(stamp ns, linear[:m] as floats); Invalid if malformed, of another frame or non-finite."""
        if self.template.matches(data):
            ns, lin = stamp_ns(data), self._VEC.unpack_from(data, self.template.start)
        else:
            msg = _deserialize(data, TwistStamped)
            if msg.header.frame_id != self.frame:
                raise Invalid("frame_id", f"frame_id {msg.header.frame_id!r}, expected {self.frame!r}")
            lin = (msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z)
            ns = convert.stamp_to_ns(msg.header.stamp)
        v = tuple(lin[: self.m])
        if not all(map(math.isfinite, v)):
            raise Invalid("non_finite")
        return ns, v


class TwistValuesCodec:
    """A TwistStamped with a fixed frame, or (stamped=False) a geometry_msgs/Twist, as its six values
    (linear x, y, z, angular x, y, z): the lab's /<robot>/cmd_vel either way (docs/robots.md)."""

    _SIX = struct.Struct("<6d")

    def __init__(self, frame: str, stamped: bool = True):
        self.frame, self.stamped = frame, stamped
        proto = zero_padding(convert.values_to_twist(convert.ns_to_stamp(0) if stamped else None, frame, [0.0] * 6))
        self.start = len(proto) - 48  # linear then angular, 3 float64 each, at the end
        self.template = _Template(proto, self.start, len(proto)) if stamped else None
        self.head = proto[:self.start]

    def encode(self, ns: int | None, values) -> bytes:
        payload = self._SIX.pack(*(float(x) for x in values))
        return self.template.build(ns, payload) if self.stamped else self.head + payload

    def decode(self, data: bytes) -> tuple[int | None, tuple[float, ...]]:
        """(stamp ns, or None for a Twist; the six values); Invalid if malformed, of another frame
        or non-finite."""
        if self.template.matches(data) if self.stamped else (data[:self.start] == self.head
                                                              and 0 <= len(data) - self.start - 48 < 4):
            values = self._SIX.unpack_from(data, self.start)
            ns = stamp_ns(data) if self.stamped else None
        elif self.stamped:
            msg = _deserialize(data, TwistStamped)
            if msg.header.frame_id != self.frame:
                raise Invalid("frame_id", f"frame_id {msg.header.frame_id!r}, expected {self.frame!r}")
            ns, values = convert.stamp_to_ns(msg.header.stamp), convert.twist_values(msg.twist)
        else:
            ns, values = None, convert.twist_values(_deserialize(data, Twist))
        if not all(map(math.isfinite, values)):
            raise Invalid("non_finite")
        return ns, values


def unicycle_values(values) -> tuple[float, float]:
    """(v, omega) of a twist's six values; Invalid (not_unicycle) unless linear.y, linear.z,
    angular.x and angular.y are zero."""
    if any(values[1:5]):
        raise Invalid("not_unicycle", f"linear {tuple(values[:3])}, angular {tuple(values[3:])}")
    return values[0], values[5]


class UnicycleTwistCodec:
    """A unicycle's command: TwistStamped with linear.x = v, angular.z = omega and every other
    component zero (TurtleBot3's and Nav2's cmd_vel on Jazzy)."""

    def __init__(self, frame: str):
        self.frame = frame
        self.twist = TwistValuesCodec(frame)

    def encode(self, ns: int, vw) -> bytes:
        return self.twist.encode(ns, (vw[0], 0.0, 0.0, 0.0, 0.0, vw[1]))

    def decode(self, data: bytes) -> tuple[int, tuple[float, float]]:
        """(stamp ns, (v, omega)); Invalid if malformed, of another frame, non-finite or not a
        unicycle's."""
        ns, values = self.twist.decode(data)
        return ns, unicycle_values(values)


def command_codec(frame: str, m: int, unicycle: bool):
    """The codec of an agent's command: TwistCodec (linear = u), or UnicycleTwistCodec (v, omega)."""
    return UnicycleTwistCodec(frame) if unicycle else TwistCodec(frame, m)


# ------------------------------------------------------------------------------------- poses

_POSE = struct.Struct("<7d")  # geometry_msgs/Pose: position xyz, orientation xyzw


class PosesCodec:
    """/world/poses: n poses (positions change, the frames' quaternions are fixed)."""

    def __init__(self, frame: str, quaternions):
        self.frame = frame
        self.n = len(quaternions)
        proto = zero_padding(convert.poses_to_msg(convert.ns_to_stamp(0), frame, np.zeros((self.n, 3)), None,
                                                  list(quaternions)))
        start = len(proto) - 56 * self.n  # n x (position xyz, orientation xyzw), float64, at the end
        self.template = _Template(proto, start, len(proto))
        self._block = np.array([[0.0, 0.0, 0.0, *qt] for qt in quaternions]).reshape(self.n, 7)

    def encode(self, ns: int, q: np.ndarray, quaternions: np.ndarray | None = None) -> bytes:
        """Positions q (n, m); `quaternions` (n, 4): orientations that change (a unicycle's heading)."""
        block = self._block
        block[:, : q.shape[1]] = q
        if quaternions is not None:
            block[:, 3:] = quaternions
        return self.template.build(ns, block.tobytes())

    def decode_pose(self, data: bytes, index: int) -> tuple[int, tuple, tuple]:
        """(stamp ns, position (x, y, z), orientation (x, y, z, w)) of pose `index` (0-based),
        read in place when the bytes have this codec's layout (frame, number of poses: the
        quaternions of the prototype do not matter); anything else is deserialized and
        classified. Invalid (frame_id, size, malformed, non_finite) if that pose cannot be used."""
        if self.template.matches(data):
            ns, v = stamp_ns(data), _POSE.unpack_from(data, self.template.start + _POSE.size * index)
        else:
            msg = _pose_array(data, self.n, self.frame)
            p, o = msg.poses[index].position, msg.poses[index].orientation
            ns, v = convert.stamp_to_ns(msg.header.stamp), (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
        if not all(map(math.isfinite, v)):
            raise Invalid("non_finite")
        _check_unit(v[3:])
        return ns, v[:3], v[3:]


class PoseStampedCodec:
    """/<robot>/pose in the lab interface: a PoseStamped in a fixed frame (`world`)."""

    def __init__(self, frame: str):
        self.frame = frame
        proto = zero_padding(convert.pose_stamped(convert.ns_to_stamp(0), frame, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
        self.template = _Template(proto, len(proto) - _POSE.size, len(proto))

    def encode(self, ns: int, position, quaternion) -> bytes:
        p = (float(position[0]), float(position[1]), float(position[2]) if len(position) > 2 else 0.0)
        return self.template.build(ns, _POSE.pack(*p, *(float(x) for x in quaternion)))

    def decode(self, data: bytes) -> tuple[int, tuple, tuple]:
        """(stamp ns, position (x, y, z), orientation (x, y, z, w)); Invalid (malformed, frame_id,
        non_finite) otherwise."""
        if self.template.matches(data):
            ns, v = stamp_ns(data), _POSE.unpack_from(data, self.template.start)
        else:
            msg = _deserialize(data, PoseStamped)
            if msg.header.frame_id != self.frame:
                raise Invalid("frame_id", f"frame_id {msg.header.frame_id!r}, expected {self.frame!r}")
            p, o = msg.pose.position, msg.pose.orientation
            ns, v = convert.stamp_to_ns(msg.header.stamp), (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
        if not all(map(math.isfinite, v)):
            raise Invalid("non_finite")
        _check_unit(v[3:])
        return ns, v[:3], v[3:]


#: how far from 1 an orientation quaternion's squared norm may be (the world's are unit to 1e-16)
UNIT_TOLERANCE = 1e-6


def _check_unit(quaternion) -> None:
    """Invalid (malformed) unless a unit quaternion: a zero one has no rotation (scipy raises)."""
    if not abs(sum(x * x for x in quaternion) - 1.0) <= UNIT_TOLERANCE:
        raise Invalid("malformed", f"orientation {tuple(quaternion)} is not a unit quaternion")


def decode_poses(data: bytes, n: int, m: int, frame: str):
    """(stamp ns, q (n, m), rotations (n, m, m)) of a /world/poses message, validated."""
    msg = _pose_array(data, n, frame)
    for pose in msg.poses:
        o = pose.orientation
        if not all(map(math.isfinite, (o.x, o.y, o.z, o.w))):
            raise Invalid("non_finite")
        _check_unit((o.x, o.y, o.z, o.w))
    q, r = convert.msg_to_poses(msg, m)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(r))):
        raise Invalid("non_finite")
    return convert.stamp_to_ns(msg.header.stamp), q, r


def _pose_array(data: bytes, n: int, frame: str) -> PoseArray:
    """The deserialized PoseArray, if it is n poses in `frame`; else Invalid (malformed,
    frame_id, size)."""
    msg = _deserialize(data, PoseArray)
    if msg.header.frame_id != frame:
        raise Invalid("frame_id", f"frame_id {msg.header.frame_id!r}, expected {frame!r}")
    if len(msg.poses) != n:
        raise Invalid("size", f"{len(msg.poses)} poses, expected {n}")
    return msg


# ------------------------------------------------------------------------------------- clock

_CDR_LE = b"\x00\x01\x00\x00"


def clock_bytes(ns: int) -> bytes:
    """rosgraph_msgs/Clock: just the Time."""
    return _CDR_LE + _stamp_bytes(ns)


def _deserialize(data: bytes, msg_type):
    try:
        return deserialize_message(data, msg_type)
    except Exception as err:  # rclpy raises several types for truncated or garbage CDR
        raise Invalid("malformed", f"{type(err).__name__}: {err}"[:200]) from None


# ------------------------------------------------------------------------------------ stamps

def warmup_stamp(k: int, rate_hz: float) -> int:
    """The stamp, in ns, of warm-up step k < 0: before the run's t = 0, on its grid."""
    return -convert.time_to_ns(-k / rate_hz)


def check_warmup_stamp(ns: int, rate_hz: float) -> int:
    """The step k < 0 of a warm-up stamp; Invalid (stamp_grid) unless it is one."""
    k = round(ns * rate_hz / _NS)
    if k >= 0 or warmup_stamp(k, rate_hz) != ns:
        raise Invalid("stamp_grid", f"stamp {ns} ns is not a warm-up sample time of {rate_hz:g} Hz")
    return k


def check_plausible(rows, low_sq, high_sq) -> None:
    """Invalid (implausible) unless every neighbour's squared distance lies in [low_sq, high_sq]
    (per neighbour, in order): a true measurement of an edge is inside its collision and sensing
    radii (docs/reliability.md "Plausible measurements")."""
    for row, lo, hi in zip(rows, low_sq, high_sq):
        sq = sum(x * x for x in row)
        if not lo <= sq <= hi:
            raise Invalid("implausible", f"a neighbour at {math.sqrt(sq):.6g} m, outside [{math.sqrt(lo):.6g}, "
                                         f"{math.sqrt(hi):.6g}] m")


def check_stamp(ns: int, rate_hz: float, newest_ns: int, now_ns: int, lead_ns: int) -> int:
    """The sample index k of a stamp that is on the run's grid (t_k = k / rate), newer than
    `newest_ns` (the last accepted one) and at most `lead_ns` ahead of `now_ns` (this node's
    clock); else Invalid (stamp_grid, stamp_past, stamp_future). A node whose sim clock has not
    started (now_ns = 0: no /clock yet, e.g. fed from a bag without one) skips the last check."""
    k = round(ns * rate_hz / _NS)
    if k < 0 or convert.time_to_ns(k / rate_hz) != ns:
        raise Invalid("stamp_grid", f"stamp {ns} ns is not a sample time of {rate_hz:g} Hz")
    if ns <= newest_ns:
        raise Invalid("stamp_past", f"stamp {ns} ns, newest accepted {newest_ns} ns")
    if now_ns > 0 and ns > now_ns + lead_ns:
        raise Invalid("stamp_future", f"stamp {ns} ns is more than {lead_ns} ns ahead of the clock {now_ns} ns")
    return k
