"""A recorded bag -> (Scenario, Trajectory), with no live system: the bag carries the scenario
and the run description (an MCAP metadata record), and /world/poses carries the truth."""
from __future__ import annotations

import numpy as np
from rclpy.serialization import deserialize_message

from ppc_formation_msgs_py import convert, topics

from . import reader
from .schema import message_class
from .validate import Bag, BagError, locate, open_bag
from ..core.channel import Channel
from ..core.scenario import scenario_from_text
from ..core.simulate import make_trajectory

RUN_KEYS = ("law", "rate_hz", "duration", "disturbance_scale", "frame_seed")


def find_bag(path):
    """A bag directory, a .mcap file, or a run directory that holds bag/ (its path)."""
    return locate(path, metadata=False).path


def open_run_bag(path) -> Bag:
    """The checks for a bag this module can turn into a run (raises BagError)."""
    return open_bag(path, topics=[topics.WORLD_POSES], messages=True, run=True)


def trajectory_from_bag(bag):
    bag = bag if isinstance(bag, Bag) else open_run_bag(bag)
    text, run = reader.run_metadata(bag)
    missing = [k for k in RUN_KEYS if k not in run]
    if missing:
        raise BagError(bag.path, f"its run record lacks {', '.join(missing)}")
    sc = scenario_from_text(text, source=str(bag.path))
    # a run record without channel keys takes the scenario's own channel
    ch = Channel(delay_s=run.get("channel_delay_s", sc.channel.delay_s),
                 jitter_s=run.get("channel_jitter_s", sc.channel.jitter_s), seed=run.get("channel_seed", sc.channel.seed))
    sc = sc.with_overrides(method="sampled", law=run["law"], rate_hz=run["rate_hz"], duration=run["duration"],
                           disturbance_scale=run["disturbance_scale"], frame_seed=run["frame_seed"], channel=ch,
                           delay_bound_s=run.get("delay_bound_s"))
    pose_type = message_class("geometry_msgs/msg/PoseArray")
    t, q, wall = [], [], []
    for k, (_, _, data, _, publish_ns) in enumerate(reader.messages(bag, [topics.WORLD_POSES])):
        try:
            msg = deserialize_message(data, pose_type)
            poses = convert.msg_to_poses(msg, sc.m)[0]
        except (RuntimeError, ValueError, TypeError, IndexError) as exc:
            raise BagError(bag.path, f"{topics.WORLD_POSES} message {k} is not a PoseArray "
                                     f"({exc.__class__.__name__})") from None
        if poses.shape != (sc.n, sc.m):
            raise BagError(bag.path, f"{topics.WORLD_POSES} message {k} holds {len(poses)} poses; "
                                     f"the scenario has {sc.n} agents")
        t.append(convert.stamp_to_ns(msg.header.stamp))
        q.append(poses)
        wall.append(publish_ns)
    order = np.argsort(t, kind="stable")
    t_ns = np.asarray(t)[order]
    if len(set(t_ns.tolist())) != len(t_ns):
        raise BagError(bag.path, f"{topics.WORLD_POSES} has repeated stamps")
    times = np.array([k / sc.rate_hz for k in range(len(t_ns))])
    if [convert.time_to_ns(x) for x in times] != t_ns.tolist():
        raise BagError(bag.path, f"{topics.WORLD_POSES} stamps are not the steps t_k = k / {sc.rate_hz:g} Hz "
                                 "(lost messages?)")
    q = np.asarray(q)[order]
    meta = dict(scenario=sc.name, controller=sc.law, method="sampled", rate_hz=sc.rate_hz,
                duration_s=float(times[-1]), n_agents=sc.n, dimension=sc.m, disturbance_scale=sc.disturbance_scale,
                steps=len(times) - 1, wall_time_s=(max(wall) - min(wall)) / 1e9)
    return sc, make_trajectory(sc, times, q, meta), run
