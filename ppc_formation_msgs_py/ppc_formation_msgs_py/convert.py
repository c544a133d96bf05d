"""numpy <-> message converters, over standard common_interfaces types.

Sign convention (docs/conventions.md "Frames"): a neighbour measurement is the neighbour's
position relative to the agent, in the agent's frame, z_ij = R_i^T (q_j - q_i). The paper's
q~_ij^i = q_i - q_j is its NEGATIVE; `AgentController` applies the sign, nothing here does.

Times: a stamp carries t_k rounded to the nanosecond; `stamp_to_time` returns ns / 1e9, which
is exactly k / rate whenever k / rate is a whole number of nanoseconds.
"""
from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped, Quaternion, Twist, TwistStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

# ---------------------------------------------------------------------------------------- time


def time_to_ns(t: float) -> int:
    if not math.isfinite(t) or t < 0:  # math, not numpy: this runs for every message
        raise ValueError(f"sim time must be finite and >= 0, got {t!r}")
    return int(round(t * 1e9))


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def time_to_stamp(t: float) -> Time:
    return ns_to_stamp(time_to_ns(t))


def stamp_to_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def stamp_to_time(stamp: Time) -> float:
    return stamp_to_ns(stamp) / 1e9


def clock_msg(t: float) -> Clock:
    return Clock(clock=time_to_stamp(t))


# ------------------------------------------------------------------------------ point clouds

NEIGHBOR_FIELDS = (("x", PointField.FLOAT64), ("y", PointField.FLOAT64), ("z", PointField.FLOAT64),
                   ("id", PointField.UINT32))
EDGE_FIELDS = (("id", PointField.UINT32), ("e", PointField.FLOAT64), ("e_lower", PointField.FLOAT64),
               ("e_upper", PointField.FLOAT64), ("margin", PointField.FLOAT64))
_NP = {PointField.FLOAT64: "<f8", PointField.UINT32: "<u4"}


def _dtype(fields) -> np.dtype:
    return np.dtype([(name, _NP[kind]) for name, kind in fields])


def _cloud(stamp: Time, frame: str, fields, records: np.ndarray) -> PointCloud2:
    dt = _dtype(fields)
    msg = PointCloud2()
    msg.header = Header(stamp=stamp, frame_id=frame)
    msg.height, msg.width = 1, len(records)
    msg.fields = [PointField(name=name, offset=dt.fields[name][1], datatype=kind, count=1)
                  for name, kind in fields]
    msg.is_bigendian, msg.point_step = False, dt.itemsize
    msg.row_step = dt.itemsize * len(records)
    msg.data = records.astype(dt, copy=False).tobytes()
    msg.is_dense = True
    return msg


def _records(msg: PointCloud2, fields) -> np.ndarray:
    dt = _dtype(fields)
    got = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    want = [(name, dt.fields[name][1], kind, 1) for name, kind in fields]
    if got != want or msg.point_step != dt.itemsize or msg.is_bigendian or msg.height != 1:
        raise ValueError(f"unexpected PointCloud2 layout {got} (point_step {msg.point_step}); expected {want}")
    if len(msg.data) != msg.width * dt.itemsize:
        raise ValueError(f"PointCloud2 data has {len(msg.data)} bytes for {msg.width} points of {dt.itemsize}")
    return np.frombuffer(bytes(msg.data), dtype=dt)


def neighbors_to_msg(stamp: Time, frame: str, ids, relative: np.ndarray) -> PointCloud2:
    """One point per neighbour j: x, y, z = R_i^T (q_j - q_i) (z = 0 in 2D), id = j."""
    rel = np.asarray(relative, dtype=float)
    rec = np.zeros(len(ids), dtype=_dtype(NEIGHBOR_FIELDS))
    for c, name in enumerate("xyz"[: rel.shape[1]]):
        rec[name] = rel[:, c]
    rec["id"] = ids
    return _cloud(stamp, frame, NEIGHBOR_FIELDS, rec)


def msg_to_neighbors(msg: PointCloud2, m: int) -> tuple[np.ndarray, np.ndarray]:
    """(ids (k,), relative positions (k, m)) from a neighbours cloud."""
    rec = _records(msg, NEIGHBOR_FIELDS)
    rel = np.column_stack([rec[name] for name in "xyz"[:m]])
    return rec["id"].astype(int), rel


def edges_to_msg(stamp: Time, frame: str, ids, e, e_lower, e_upper, margin) -> PointCloud2:
    """An agent's view of its edges: neighbour id, error, signed lower bound, upper bound, margin."""
    rec = np.zeros(len(ids), dtype=_dtype(EDGE_FIELDS))
    rec["id"], rec["e"], rec["e_lower"], rec["e_upper"], rec["margin"] = ids, e, e_lower, e_upper, margin
    return _cloud(stamp, frame, EDGE_FIELDS, rec)


def msg_to_edges(msg: PointCloud2) -> np.ndarray:
    return _records(msg, EDGE_FIELDS)


# ------------------------------------------------------------------------------------ twists

def vector_to_twist(stamp: Time, frame: str, v) -> TwistStamped:
    """`linear` = v (z = 0 in 2D); angular = 0."""
    msg = TwistStamped()
    msg.header = Header(stamp=stamp, frame_id=frame)
    v = [float(x) for x in v]
    msg.twist.linear.x, msg.twist.linear.y = v[0], v[1]
    msg.twist.linear.z = v[2] if len(v) > 2 else 0.0
    return msg


def twist_to_vector(msg: TwistStamped, m: int) -> np.ndarray:
    lin = msg.twist.linear
    return np.array([lin.x, lin.y, lin.z][:m])


def values_to_twist(stamp: Time | None, frame: str, values):
    """A TwistStamped (or, with no stamp, a Twist) of six values: linear x, y, z, angular x, y, z."""
    twist = Twist()
    (twist.linear.x, twist.linear.y, twist.linear.z, twist.angular.x, twist.angular.y,
     twist.angular.z) = (float(x) for x in values)
    if stamp is None:
        return twist
    return TwistStamped(header=Header(stamp=stamp, frame_id=frame), twist=twist)


def twist_values(twist: Twist) -> tuple[float, ...]:
    """The six values of a Twist: linear x, y, z, angular x, y, z."""
    lin, ang = twist.linear, twist.angular
    return lin.x, lin.y, lin.z, ang.x, ang.y, ang.z


# ------------------------------------------------------------------------------------- poses

def rotation_to_quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix; a 2D rotation is a rotation about z, in closed form
    (w >= 0). A 3D one goes through scipy's Rotation, imported here: scipy.spatial costs 0.3-0.5 s
    to import, on the critical path of every world node's start (the world starts last)."""
    r = np.asarray(r, dtype=float)
    if r.shape == (2, 2):
        x, y, z, w = yaw_quaternions([math.atan2(r[1, 0], r[0, 0])])[0]
        return float(x), float(y), float(z), float(w)
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(r).as_quat()
    return float(x), float(y), float(z), float(w)


def quaternion_to_rotation(q: Quaternion, m: int) -> np.ndarray:
    """The (m, m) rotation of a quaternion; for m = 2, its rotation about z, in closed form."""
    if m == 2:
        yaw = quaternion_yaw(q.x, q.y, q.z, q.w)
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([[c, -s], [s, c]])
    from scipy.spatial.transform import Rotation

    r = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    return r[:m, :m]


def poses_to_msg(stamp: Time, frame: str, q: np.ndarray, rotations, quaternions=None) -> PoseArray:
    """poses[i-1]: agent i's world position and, as orientation, its frame's rotation R_i."""
    msg = PoseArray()
    msg.header = Header(stamp=stamp, frame_id=frame)
    quats = quaternions or [rotation_to_quaternion(r) for r in rotations]
    for p, (x, y, z, w) in zip(np.asarray(q, dtype=float), quats):
        pose = Pose()
        pose.position = Point(x=float(p[0]), y=float(p[1]), z=float(p[2]) if len(p) > 2 else 0.0)
        pose.orientation = Quaternion(x=x, y=y, z=z, w=w)
        msg.poses.append(pose)
    return msg


def yaw_quaternions(heading: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions (x, y, z, w) of rotations by headings (n,) about z."""
    half = 0.5 * np.asarray(heading, dtype=float)
    zeros = np.zeros_like(half)
    return np.column_stack([zeros, zeros, np.sin(half), np.cos(half)])


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """The heading (rotation about z) of a quaternion (x, y, z, w)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def pose_stamped(stamp: Time, frame: str, position, quaternion) -> PoseStamped:
    """A PoseStamped of a position (2 or 3 values; z = 0 in 2D) and a quaternion (x, y, z, w)."""
    msg = PoseStamped(header=Header(stamp=stamp, frame_id=frame))
    msg.pose.position = _point(position)
    msg.pose.orientation = Quaternion(x=float(quaternion[0]), y=float(quaternion[1]), z=float(quaternion[2]),
                                      w=float(quaternion[3]))
    return msg


def msg_to_poses(msg: PoseArray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """(q (n, m), R (n, m, m)) from a PoseArray."""
    q = np.array([[p.position.x, p.position.y, p.position.z][:m] for p in msg.poses])
    r = np.array([quaternion_to_rotation(p.orientation, m) for p in msg.poses])
    return q, r


# ------------------------------------------------------------------------- raw CDR headers

def stamp_ns_from_cdr(data) -> int:
    """The header stamp (ns) of a serialized message whose first field is a std_msgs/Header
    (PoseArray, PointCloud2, TwistStamped, ...), read from the raw CDR bytes without
    deserializing: 4 bytes of encapsulation, then int32 sec and uint32 nanosec."""
    import struct

    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError("not a CDR message with a header (too short or unknown encapsulation)")
    sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nanosec


# -------------------------------------------------------------------------------- markers

#: the margin at which an edge is drawn fully "inside" (green); 0.5 is the funnel's centre
MARGIN_FULL = 0.5


def margin_rgba(margin) -> np.ndarray:
    """(k, 4) RGBA colours of funnel margins, inside -> outside: green at the funnel's centre
    (margin >= 0.5), through yellow, to red at the bound; outside (margin <= 0, or NaN) it is
    magenta, so an exit stands out from an edge that is merely close."""
    mg = np.atleast_1d(np.asarray(margin, dtype=float))
    s = np.clip(np.nan_to_num(mg, nan=-1.0) / MARGIN_FULL, 0.0, 1.0)
    rgba = np.column_stack([np.minimum(1.0, 2.0 * (1.0 - s)), np.minimum(1.0, 2.0 * s), np.zeros_like(s),
                            np.ones_like(s)])
    out = ~(mg > 0)
    rgba[out] = (1.0, 0.0, 1.0, 1.0)
    return rgba


def _point(p):
    from geometry_msgs.msg import Point

    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]) if len(p) > 2 else 0.0)


#: an edge whose margin is not known (its agent sent no view of that step): grey, opaque
NO_VIEW_RGBA = (0.55, 0.55, 0.55, 1.0)


def markers_to_msg(stamp: Time, frame: str, q, radii, edges, margins, ghost=None, ghost_edges=(), unknown=(),
                   bodies=None, headings=None):
    """The formation as a visualization_msgs/MarkerArray, in namespaces
    - `agents`: a sphere per agent (id i, diameter 2 r_si) at its body (`bodies`, else q), and
      `labels`: its id as text; with `headings`, `headings`: an arrow per agent from its body
      along its heading (a unicycle, whose point q_i the edges join is ahead of its body);
    - `edges`: a 2-point LINE_LIST per edge (id = the edge's index), coloured by `margin_rgba`,
      or NO_VIEW_RGBA for the edges indexed in `unknown`;
    - `target`: the target shape `ghost` (already aligned to q) as translucent lines (id 0) and
      spheres (id 1), over `ghost_edges` (pairs of agent ids)."""
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray

    q = np.asarray(q, dtype=float)
    header = Header(stamp=stamp, frame_id=frame)
    arr = MarkerArray()

    def marker(ns, mid, kind, rgba, scale):
        mk = Marker(header=header, ns=ns, id=int(mid), type=kind, action=Marker.ADD)
        mk.pose.orientation.w = 1.0
        mk.scale.x, mk.scale.y, mk.scale.z = scale
        mk.color = ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))
        arr.markers.append(mk)
        return mk

    at = q if bodies is None else np.asarray(bodies, dtype=float)
    for a, (p, r) in enumerate(zip(at, radii)):
        d = 2.0 * float(r) if r > 0 else 0.1
        mk = marker("agents", a + 1, Marker.SPHERE, (0.2, 0.45, 0.9, 1.0), (d, d, d))
        mk.pose.position = _point(p)
        txt = marker("labels", a + 1, Marker.TEXT_VIEW_FACING, (1.0, 1.0, 1.0, 1.0), (0.0, 0.0, 0.25))
        txt.pose.position = _point(p)
        txt.pose.position.z += d
        txt.text = str(a + 1)
        if headings is not None:
            arrow = marker("headings", a + 1, Marker.ARROW, (1.0, 0.6, 0.0, 1.0), (0.03, 0.06, 0.08))
            tip = np.asarray(p, dtype=float) + max(d, 0.15) * np.array([math.cos(headings[a]), math.sin(headings[a])])
            arrow.points = [_point(p), _point(tip)]
    colours = margin_rgba(margins)
    colours[list(unknown)] = NO_VIEW_RGBA
    for k, ((i, j), rgba) in enumerate(zip(edges, colours)):
        mk = marker("edges", k, Marker.LINE_LIST, rgba, (0.04, 0.0, 0.0))
        mk.points = [_point(q[i - 1]), _point(q[j - 1])]
    if ghost is not None:
        grey = (0.7, 0.7, 0.7, 0.35)
        lines = marker("target", 0, Marker.LINE_LIST, grey, (0.02, 0.0, 0.0))
        lines.points = [_point(ghost[v - 1]) for pair in ghost_edges for v in pair]
        dots = marker("target", 1, Marker.SPHERE_LIST, grey, (0.12, 0.12, 0.12))
        dots.points = [_point(p) for p in np.asarray(ghost, dtype=float)]
    return arr


# --------------------------------------------------------------------------------- teleop

def twist_to_velocity(msg, m: int, max_speed: float) -> np.ndarray:
    """A teleop geometry_msgs/Twist (world frame) as the formation's v_d (m,); raises
    ValueError naming what is wrong for a non-finite value, a speed above `max_speed`, or a
    z component in 2D. The angular part does not move a centroid and is ignored."""
    lin = msg.linear
    v = np.array([lin.x, lin.y, lin.z], dtype=float)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"non-finite linear velocity {v.tolist()}")
    if m == 2 and v[2] != 0.0:
        raise ValueError(f"linear.z = {v[2]:g} in a 2D formation")
    speed = float(np.linalg.norm(v[:m]))
    if speed > max_speed:
        raise ValueError(f"speed {speed:.3g} m/s exceeds the limit {max_speed:g} m/s")
    return v[:m]
