"""A test probe: it records what each agent received on /agent_<i>/neighbors, and /world/poses,
and writes the first `steps` stamps that it holds on every one of those topics to an npz file.
Not the first `steps` of each: its readers may match the world's writers a little after the
world saw them matched, and miss step 0 on one topic (a fresh-clone suite saw the poses start at
1 ms while the measurements started at 0)."""
import sys

import numpy as np
import scipy.spatial.transform  # noqa: F401  (convert imports it in the first callback: >1 s on a loaded machine, enough
#                                  for a 0.1 s run to end and the launcher to stop the probe before it wrote anything)
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from scipy.spatial.transform import Rotation  # noqa: F401 - loaded before the run, not in a callback
from sensor_msgs.msg import PointCloud2

from ppc_formation_msgs_py import convert, qos, topics
from ppc_formation_ros.nodes.params import declare
from ppc_formation_ros.nodes.spin import run_node


class Probe(Node):
    def __init__(self):
        super().__init__("probe")
        self.done = Future()
        self.n = declare(self, "n", 1, "agents")
        self.m = declare(self, "m", 2, "dimension")
        self.steps = declare(self, "steps", 10, "steps to keep")
        self.out = declare(self, "output", "", "npz")
        self.meas = {i: {} for i in range(1, self.n + 1)}
        self.poses = {}
        for i in range(1, self.n + 1):
            self.create_subscription(PointCloud2, topics.neighbors(i), lambda msg, a=i: self._on_meas(a, msg), qos.CONTROL)
        self.create_subscription(PoseArray, topics.WORLD_POSES, self._on_poses, qos.STATE)
        self.create_subscription(Clock, topics.CLOCK, lambda msg: None, qos.CLOCK)  # the world waits for it

    def _on_meas(self, agent, msg):
        ns = convert.stamp_to_ns(msg.header.stamp)
        if len(self.meas[agent]) < 2 * self.steps:
            ids, rel = convert.msg_to_neighbors(msg, self.m)
            self.meas[agent][ns] = (ids, rel, msg.header.frame_id)
        self._maybe_done()

    def _on_poses(self, msg):
        if len(self.poses) < 2 * self.steps:
            self.poses[convert.stamp_to_ns(msg.header.stamp)] = convert.msg_to_poses(msg, self.m)
        self._maybe_done()

    def _maybe_done(self):
        if self.done.done():
            return
        common = set(self.poses).intersection(*self.meas.values())
        if len(common) < self.steps:
            return
        arrays = {}
        for ns in sorted(common)[:self.steps]:
            arrays[f"q_{ns}"], arrays[f"r_{ns}"] = self.poses[ns]
            for i, per in self.meas.items():
                ids, rel, frame = per[ns]
                arrays[f"ids_{i}_{ns}"], arrays[f"rel_{i}_{ns}"] = ids, rel
                arrays[f"frame_{i}_{ns}"] = np.array(frame)
        np.savez(self.out, **arrays)
        self.done.set_result(0)


if __name__ == "__main__":
    sys.exit(run_node(Probe, sys.argv[1:]))
