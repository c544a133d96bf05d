"""A recorded bag -> (Scenario, Trajectory), with no live system: the bag carries the scenario
and the run description (an MCAP metadata record), and /world/poses carries the truth."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from rclpy.serialization import deserialize_message

from ppc_formation_msgs_py import convert, topics

from .bag import reader
from .bag.schema import message_class
from .core.scenario import scenario_from_text
from .core.simulate import make_trajectory


def find_bag(path) -> Path:
    """A bag directory, a .mcap file, or a run directory that holds bag/."""
    path = Path(path)
    if path.is_dir() and (path / "bag").is_dir():
        return path / "bag"
    return path


def trajectory_from_bag(bag):
    bag = find_bag(bag)
    text, run = reader.run_metadata(bag)
    sc = scenario_from_text(text, source=str(bag)).with_overrides(
        method="sampled", law=run["law"], rate_hz=run["rate_hz"], duration=run["duration"],
        disturbance_scale=run["disturbance_scale"], frame_seed=run["frame_seed"])
    pose_type = message_class("geometry_msgs/msg/PoseArray")
    t, q, wall = [], [], []
    for _, _, data, _, publish_ns in reader.messages(bag, [topics.WORLD_POSES]):
        msg = deserialize_message(data, pose_type)
        t.append(convert.stamp_to_ns(msg.header.stamp))
        q.append(convert.msg_to_poses(msg, sc.m)[0])
        wall.append(publish_ns)
    order = np.argsort(t, kind="stable")
    t_ns = np.asarray(t)[order]
    if len(set(t_ns.tolist())) != len(t_ns):
        raise ValueError(f"{bag}: /world/poses has repeated stamps")
    times = np.array([k / sc.rate_hz for k in range(len(t_ns))])
    if [convert.time_to_ns(x) for x in times] != t_ns.tolist():
        raise ValueError(f"{bag}: /world/poses stamps are not the steps t_k = k / {sc.rate_hz:g} Hz (lost messages?)")
    q = np.asarray(q)[order]
    meta = dict(scenario=sc.name, controller=sc.law, method="sampled", rate_hz=sc.rate_hz,
                duration_s=float(times[-1]), n_agents=sc.n, dimension=sc.m, disturbance_scale=sc.disturbance_scale,
                steps=len(times) - 1, wall_time_s=(max(wall) - min(wall)) / 1e9)
    return sc, make_trajectory(sc, times, q, meta), run
