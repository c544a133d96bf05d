"""The markers node: the formation for RViz and Foxglove, on /formation/markers (MarkerArray,
frame `world`), from /world/poses and the agents' /agent_<i>/edges. The agents are untouched.

- Agents are spheres (diameter 2 r_si) with their ids as text.
- Each edge (i, j) is a line coloured by its funnel margin (`convert.margin_rgba`: green at the
  funnel's centre, yellow, red at the bound, magenta outside), as agent min(i, j) sees it.
- The target shape is a translucent ghost, aligned to the current formation by the proper
  rotation and translation of least squares (core/alignment.py).

Rate limit: at most `rate_hz` MarkerArrays per second of sim time (the messages' stamps). It
publishes the first step t_k >= the previous one + 1/rate_hz whose pose and edge views have all
arrived, so a lockstep run gives the same markers on every run. A step whose views have not all
arrived when poses `VIEW_WAIT_S` of sim time newer have is drawn with those it has, the other
edges grey: an agent that stopped (killed under --on-agent-exit stop) sends no more views, and
before, the markers stopped for good and kept every later pose. Messages are taken raw and
only the chosen steps are deserialized, so the node keeps up with a 1 kHz lockstep run.
"""
from __future__ import annotations

import sys

import numpy as np
from geometry_msgs.msg import PoseArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.task import Future
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from ppc_formation_msgs_py import convert, frames, qos, topics

from ..core.alignment import align_target
from ..core.errors import ScenarioError
from ..core.scenario import load_scenario
from .params import declare, reject_changes
from .spin import NodeFailed, run_node
from .tap import Tap

DRAIN_PERIOD_S = 0.01  # wall s between takes of what was received
VIEW_WAIT_S = 0.25  # sim s a step waits for its edge views before it is drawn without the missing ones


class MarkersNode(Node):
    def __init__(self, **kwargs):
        super().__init__("markers", **kwargs)
        self.done = Future()
        self.failure = None
        path = declare(self, "scenario", "", "scenario YAML file (the edges, the target shape and the radii)")
        rate = declare(self, "rate_hz", 20.0, "at most this many MarkerArrays per second of sim time",
                       min_value=0.001)
        reject_changes(self)
        try:
            sc = load_scenario(path)
        except ScenarioError as err:
            raise NodeFailed(str(err), code=2) from None
        self.sc = sc
        self.period_ns = int(round(1e9 / rate))
        self.view_wait_ns = int(round(VIEW_WAIT_S * 1e9))
        self.edges = list(sc.formation.edges)
        self.agents = sorted({i for i, _ in self.edges})
        self.next_due = 0
        self.poses: dict[int, bytes] = {}
        self.views: dict[int, dict[int, bytes]] = {}
        self.published = 0
        self._warm_up()
        self.pub = self.create_publisher(MarkerArray, topics.FORMATION_MARKERS, qos.MARKERS)
        # taken in batches (nodes/tap.py): woken for each of them, the node cost a sixth of the
        # machine in a 1 kHz lockstep run, to draw 20 steps a second
        self.tap = Tap(self, "markers_tap")
        self.handlers = {topics.edges(i): (lambda data, a=i: self._on_edges(a, data)) for i in self.agents}
        self.handlers[topics.WORLD_POSES] = self._on_poses
        for topic in self.handlers:
            self.tap.subscribe(PoseArray if topic == topics.WORLD_POSES else PointCloud2, topic, qos.STATE)
        self.create_timer(DRAIN_PERIOD_S, self._drain, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"markers: {sc.n} agents, {len(self.edges)} edges, at most {rate:g} Hz of sim time")

    def _warm_up(self) -> None:
        """Run the whole pipeline once before subscribing: the first call imports and builds
        what later calls reuse, and a node blocked that long during a run would lose messages."""
        from rclpy.serialization import serialize_message

        q = self.sc.formation.q_star
        msg = convert.poses_to_msg(convert.time_to_stamp(0.0), frames.WORLD, q, [np.eye(self.sc.m)] * self.sc.n)
        q, _ = convert.msg_to_poses(deserialize_message(serialize_message(msg), PoseArray), self.sc.m)
        convert.markers_to_msg(msg.header.stamp, frames.WORLD, q, self.sc.r_s, self.edges, np.zeros(len(self.edges)),
                               align_target(self.sc.formation.q_star, q), self.edges)

    def _drain(self) -> None:
        for taken in self.tap.drain():  # in the order of receipt
            self.handlers[taken.topic](taken.data)

    def _on_poses(self, data: bytes) -> None:
        ns = convert.stamp_ns_from_cdr(data)
        if ns >= self.next_due:
            self.poses[ns] = data
            self._try_publish(ns)
        # steps still waiting for a view when this much newer poses came: drawn as they are
        while self.poses and (oldest := min(self.poses)) <= ns - self.view_wait_ns:
            self._publish(oldest)

    def _on_edges(self, agent: int, data: bytes) -> None:
        ns = convert.stamp_ns_from_cdr(data)
        if ns >= self.next_due:
            self.views.setdefault(ns, {})[agent] = data
            self._try_publish(ns)

    def _try_publish(self, ns: int) -> None:
        if ns in self.poses and len(self.views.get(ns, {})) == len(self.agents):
            self._publish(ns)

    def _publish(self, ns: int) -> None:
        """Draw step ns from its poses and the edge views that arrived; then prune."""
        views = self.views.get(ns, {})
        poses = deserialize_message(self.poses[ns], PoseArray)
        q, _ = convert.msg_to_poses(poses, self.sc.m)
        per_agent = {a: convert.msg_to_edges(deserialize_message(raw, PointCloud2)) for a, raw in views.items()}
        # edge (i, j), i < j, is drawn from agent i's view of it
        margins = [float(per_agent[i]["margin"][per_agent[i]["id"] == j][0]) if i in per_agent else float("nan")
                   for i, j in self.edges]
        unknown = [k for k, (i, _) in enumerate(self.edges) if i not in per_agent]
        ghost = align_target(self.sc.formation.q_star, q)
        self.pub.publish(convert.markers_to_msg(poses.header.stamp, frames.WORLD, q, self.sc.r_s, self.edges,
                                                margins, ghost, self.edges, unknown=unknown))
        self.published += 1
        self.next_due = ns + self.period_ns
        self.poses = {s: d for s, d in self.poses.items() if s >= self.next_due}
        self.views = {s: v for s, v in self.views.items() if s >= self.next_due}

    def on_shutdown(self) -> None:
        self.tap.destroy()
        print(f"[markers] published {self.published} MarkerArrays", flush=True)


def main(args=None):
    sys.exit(run_node(MarkersNode, args))


if __name__ == "__main__":
    main()
