"""A recorded bag -> (Scenario, Trajectory), with no live system: the bag carries the scenario
and the run description (an MCAP metadata record), and the poses carry the truth: /world/poses,
or, for a run on the lab interface, each robot's /<robot>/pose. A unicycle's pose is its body
with its heading as the orientation; the trajectory holds its point xi (docs/robots.md)."""
from __future__ import annotations

import numpy as np
from rclpy.serialization import deserialize_message

from ppc_formation_msgs_py import convert, frames, raw, topics

from . import reader
from .schema import message_class
from .validate import Bag, BagError, locate, open_bag
from ..core import robots as rb
from ..core.channel import Channel
from ..core.scenario import scenario_from_text
from ..core.simulate import make_trajectory

RUN_KEYS = ("law", "rate_hz", "duration", "disturbance_scale", "frame_seed")
#: the robot model, its projection distance, the plant and the interface; a run record without
#: them (a bag of points on our interface) takes the scenario's own
ROBOT_KEYS = ("robot_model", "projection_distance", "plant", "interface")


def find_bag(path):
    """A bag directory, a .mcap file, or a run directory that holds bag/ (its path)."""
    return locate(path, metadata=False).path


def open_run_bag(path) -> Bag:
    """The checks for a bag this module can turn into a run (raises BagError)."""
    bag = open_bag(path, run=True)
    _, run = reader.run_metadata(bag)
    if run.get("interface") == "lab":
        return open_bag(path, topics=[topics.CLOCK], messages=True, run=True)
    return open_bag(path, topics=[topics.WORLD_POSES], messages=True, run=True)


def run_scenario(bag: Bag):
    """(the run's Scenario, its run description) from the bag's run record."""
    text, run = reader.run_metadata(bag)
    missing = [k for k in RUN_KEYS if k not in run]
    if missing:
        raise BagError(bag.path, f"its run record lacks {', '.join(missing)}")
    sc = scenario_from_text(text, source=str(bag.path))
    # a run record without channel keys takes the scenario's own channel
    ch = Channel(delay_s=run.get("channel_delay_s", sc.channel.delay_s),
                 jitter_s=run.get("channel_jitter_s", sc.channel.jitter_s), seed=run.get("channel_seed", sc.channel.seed))
    unicycle = run.get("robot_model", sc.robot.model) == "unicycle"
    sc = sc.with_overrides(method="sampled", law=run["law"], rate_hz=run["rate_hz"], duration=run["duration"],
                           disturbance_scale=run["disturbance_scale"], frame_seed=run["frame_seed"], channel=ch,
                           delay_bound_s=run.get("delay_bound_s"), robot_model=run.get("robot_model"),
                           projection_distance=run.get("projection_distance") if unicycle else None,
                           plant=run.get("plant"))
    return sc, run


def trajectory_from_bag(bag):
    bag = bag if isinstance(bag, Bag) else open_run_bag(bag)
    sc, run = run_scenario(bag)
    lab = run.get("interface") == "lab"
    t_ns, body, quats, wall = (_robot_poses if lab else _world_poses)(bag, sc)
    order = np.argsort(t_ns, kind="stable")
    t_ns, body, quats = t_ns[order], body[order], quats[order]
    what = "the robots' poses" if lab else topics.WORLD_POSES
    if len(set(t_ns.tolist())) != len(t_ns):
        raise BagError(bag.path, f"{what} has repeated stamps")
    times = np.array([k / sc.rate_hz for k in range(len(t_ns))])
    if [convert.time_to_ns(x) for x in times] != t_ns.tolist():
        raise BagError(bag.path, f"{what} stamps are not the steps t_k = k / {sc.rate_hz:g} Hz (lost messages?)")
    heading = _yaw(quats) if sc.robot.unicycle else None
    meta = dict(scenario=sc.name, controller=sc.law, method="sampled", rate_hz=sc.rate_hz,
                duration_s=float(times[-1]), n_agents=sc.n, dimension=sc.m, disturbance_scale=sc.disturbance_scale,
                steps=len(times) - 1, wall_time_s=(max(wall) - min(wall)) / 1e9)
    if sc.robot.unicycle:
        meta.update(robot=sc.robot.model, projection_distance=sc.robot.projection_distance)
    if sc.plant != "kinematic":
        meta.update(plant=sc.plant)
    traj = make_trajectory(sc, times, rb.points(sc.robot, body, heading), meta)
    if sc.robot.unicycle:
        traj.heading, traj.saturated_steps = heading, saturated_commands(bag, sc)
    return sc, traj, run


def _world_poses(bag: Bag, sc):
    """(stamps ns, positions (T, n, m), quaternions (T, n, 4), publish times) of /world/poses."""
    pose_type = message_class("geometry_msgs/msg/PoseArray")
    t, q, quats, wall = [], [], [], []
    for k, (_, _, data, _, publish_ns) in enumerate(reader.messages(bag, [topics.WORLD_POSES])):
        try:
            msg = deserialize_message(data, pose_type)
            poses = convert.msg_to_poses(msg, sc.m)[0] if not sc.robot.unicycle else \
                np.array([[p.position.x, p.position.y] for p in msg.poses])
        except (RuntimeError, ValueError, TypeError, IndexError) as exc:
            raise BagError(bag.path, f"{topics.WORLD_POSES} message {k} is not a PoseArray "
                                     f"({exc.__class__.__name__})") from None
        if poses.shape != (sc.n, sc.m):
            raise BagError(bag.path, f"{topics.WORLD_POSES} message {k} holds {len(poses)} poses; "
                                     f"the scenario has {sc.n} agents")
        t.append(convert.stamp_to_ns(msg.header.stamp))
        q.append(poses)
        quats.append([(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) for p in msg.poses])
        wall.append(publish_ns)
    return np.asarray(t), np.asarray(q), np.asarray(quats, dtype=float).reshape(len(t), sc.n, 4), wall


def _robot_poses(bag: Bag, sc):
    """The same from the lab interface's /<robot>/pose topics: a step is there once every robot's is."""
    codec = raw.PoseStampedCodec(frames.WORLD)
    index = {topics.robot_pose(name): a for a, name in enumerate(sc.names)}
    steps: dict[int, dict] = {}
    wall = []
    for topic, _, data, _, publish_ns in reader.messages(bag, list(index)):
        try:
            ns, position, quaternion = codec.decode(data)
        except raw.Invalid as err:
            raise BagError(bag.path, f"{topic}: a pose that does not decode ({err})") from None
        steps.setdefault(ns, {})[index[topic]] = (position[:sc.m], quaternion)
        wall.append(publish_ns)
    gaps = [ns for ns, got in steps.items() if len(got) < sc.n]
    if gaps:
        raise BagError(bag.path, f"the poses of step t = {min(gaps) / 1e9:g} s are not every robot's "
                                 "(the motion capture lost one?)")
    if not steps:
        raise BagError(bag.path, "no robot's pose in it")
    t = np.array(sorted(steps))
    body = np.array([[steps[ns][a][0] for a in range(sc.n)] for ns in t])
    quats = np.array([[steps[ns][a][1] for a in range(sc.n)] for ns in t])
    return t, body, quats, wall


def _yaw(quats: np.ndarray) -> np.ndarray:
    """(T, n) headings of (T, n, 4) quaternions (x, y, z, w)."""
    x, y, z, w = np.moveaxis(quats, -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def saturated_commands(bag: Bag, sc) -> np.ndarray:
    """Per agent, the recorded commands at the robot's limits (core/robots.at_limit)."""
    out = np.zeros(sc.n, dtype=np.int64)
    if not sc.robot.limited:
        return out
    names = {topics.cmd_vel(i): i - 1 for i in range(1, sc.n + 1)}
    for topic, _, data, _, _ in reader.messages(bag, list(names)):
        a = names[topic]
        try:
            _, vw = raw.UnicycleTwistCodec(frames.agent_frame(a + 1)).decode(data)
        except raw.Invalid:
            continue
        out[a] += bool(rb.at_limit(sc.robot, np.array([vw]))[0])
    return out
