"""A rogue participant for the fault tests: during a run it publishes every kind of malformed
measurement on /agent_<target>/neighbors and malformed commands on /agent_<target>/cmd_vel
(or, with `viewers:=true`, garbage on /world/poses and /agent_<target>/edges, which only the
markers node and the recorder read), and records which drop reasons the nodes report on
/diagnostics. It writes a JSON file when the run's clock reaches `until` (s of sim time)."""
import json
import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2, PointField

from ppc_formation_msgs_py import convert, qos, topics
from ppc_formation_ros.nodes.params import declare
from ppc_formation_ros.nodes.spin import run_node


class Rogue(Node):
    def __init__(self):
        super().__init__("rogue")
        self.done = Future()
        self.target = declare(self, "target", 1, "agent id to attack")
        self.ids = list(declare(self, "neighbors", [0], "the target's neighbour ids"))
        self.m = declare(self, "m", 2, "dimension")
        self.start = declare(self, "start", 1.0, "sim s at which to start")
        self.until = declare(self, "until", 3.0, "sim s at which to write the output")
        self.out = declare(self, "output", "", "JSON file")
        self.viewers = declare(self, "viewers", False, "attack the viewers' inputs instead")
        self.plausibility = declare(self, "plausibility", False, "send well-formed but implausible or "
                                    "future-stamped measurements instead, after every /clock")
        self.far = declare(self, "far", 100.0, "plausibility: a distance beyond every sensing radius (m)")
        self.near = declare(self, "near", 0.001, "plausibility: a distance inside every collision radius (m)")
        self.period = declare(self, "period", 0.01, "plausibility: the run's control period (s)")
        self.now_ns = 0
        self.sent = {}
        self.reported = set()
        self.genuine = None  # plausibility: the newest measurement the world sent (its rows)
        if self.plausibility:
            self.meas = self.create_publisher(PointCloud2, topics.neighbors(self.target), qos.CONTROL)
            self.create_subscription(PointCloud2, topics.neighbors(self.target), self._overhear, qos.CONTROL)
        elif self.viewers:  # only the writers of the topics it attacks (any other is a foreign writer too)
            self.poses = self.create_publisher(PoseArray, topics.WORLD_POSES, qos.STATE)
            self.edges = self.create_publisher(PointCloud2, topics.edges(self.target), qos.STATE)
        else:
            self.meas = self.create_publisher(PointCloud2, topics.neighbors(self.target), qos.CONTROL)
            self.cmd = self.create_publisher(TwistStamped, topics.cmd_vel(self.target), qos.CONTROL)
        self.create_subscription(ClockMsg, topics.CLOCK, self._on_clock, qos.CLOCK)
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, qos.DIAGNOSTICS)
        self.create_timer(0.05, self._attack, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._round = 0

    def _on_clock(self, msg):
        self.now_ns = convert.stamp_to_ns(msg.clock)
        if self.plausibility and self.start * 1e9 <= self.now_ns < self.until * 1e9:
            self._attack_plausibility()

    def _overhear(self, msg):
        if convert.stamp_to_ns(msg.header.stamp) <= self.now_ns:  # not one of ours
            self.genuine = convert.msg_to_neighbors(msg, self.m)[1]

    def _attack_plausibility(self):
        """Right after /clock k: rows at 1e300, beyond r_c and inside r_s, then the world's own
        newest rows stamped 1, 2 and 100 periods ahead."""
        if self.genuine is None or self.meas.get_subscription_count() < 1:
            return
        frame, step = f"agent_{self.target}", round(self.period * 1e9)
        unit = np.zeros((len(self.ids), self.m))
        unit[:, 0] = 1.0
        rows = {"implausible:1e300": unit * 1e300, "implausible:far": unit * self.far,
                "implausible:near": unit * self.near}
        for label, rel in rows.items():
            self.meas.publish(convert.neighbors_to_msg(convert.ns_to_stamp(self.now_ns + step), frame, self.ids, rel))
            self.sent[label] = self.sent.get(label, 0) + 1
        for ahead in (1, 2, 100):
            stamp = convert.ns_to_stamp(self.now_ns + ahead * step)
            self.meas.publish(convert.neighbors_to_msg(stamp, frame, self.ids, self.genuine))
            self.sent[f"stamp_future:{ahead}"] = self.sent.get(f"stamp_future:{ahead}", 0) + 1

    def _on_diag(self, msg):
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if "reason" in values:
                self.reported.add(f"{values['topic']}:{values['reason']}")

    def _attack(self):
        if self.now_ns < self.start * 1e9:
            return
        if self.now_ns >= self.until * 1e9:
            if not self.done.done():
                # who reads the viewers' inputs, named by node: the writers wait for each reader
                readers = {pub.topic_name: sorted(i.node_name for i in self.get_subscriptions_info_by_topic(
                    pub.topic_name)) for pub in ((self.poses, self.edges) if self.viewers else ())}
                with open(self.out, "w") as fh:
                    json.dump({"sent": self.sent, "reported": sorted(self.reported), "readers": readers}, fh)
                self.done.set_result(0)
            return
        if self._round >= 5 or self.plausibility:  # five of each, then listen
            return
        # a side process the world does not wait for: its writers may match after sim t = 1 s
        # (seen once: agent 1 had heard none of them), and what a volatile writer sends before
        # that reaches no one
        if self.viewers:
            return self._attack_viewers()
        if self.meas.get_subscription_count() < 1 or self.cmd.get_subscription_count() < 1:
            return
        self._round += 1
        frame = f"agent_{self.target}"
        stamp = convert.ns_to_stamp(self.now_ns)
        rel = np.ones((len(self.ids), self.m))
        good = convert.neighbors_to_msg(stamp, frame, self.ids, rel)
        bad = {}
        bad["malformed"] = serialize_message(good)[:-9]  # truncated
        f32 = PointCloud2()
        f32.header = good.header
        f32.height, f32.width, f32.point_step = 1, len(self.ids), 16
        f32.row_step = 16 * len(self.ids)
        f32.fields = [PointField(name=c, offset=4 * k, datatype=PointField.FLOAT32, count=1) for k, c in enumerate("xyz")]
        f32.fields.append(PointField(name="id", offset=12, datatype=PointField.UINT32, count=1))
        f32.data = bytes(16 * len(self.ids))
        bad["layout"] = serialize_message(f32)  # wrong field types
        nan = rel.copy()
        nan[0, 0] = np.nan
        bad["non_finite"] = serialize_message(convert.neighbors_to_msg(stamp, frame, self.ids, nan))
        bad["neighbor_ids"] = serialize_message(convert.neighbors_to_msg(stamp, frame, [999] + self.ids[1:], rel))
        bad["empty"] = serialize_message(convert.neighbors_to_msg(stamp, frame, [], np.zeros((0, self.m))))
        bad["frame_id"] = serialize_message(convert.neighbors_to_msg(stamp, "agent_999", self.ids, rel))
        bad["stamp_past"] = serialize_message(convert.neighbors_to_msg(convert.ns_to_stamp(0), frame, self.ids, rel))
        for reason, data in bad.items():
            self.meas.publish(data)
            self.sent[f"{topics.neighbors(self.target)}:{reason}"] = self.sent.get(reason, 0) + 1
        cmds = {"non_finite": convert.vector_to_twist(stamp, frame, [np.nan, 0.0, 0.0]),
                "frame_id": convert.vector_to_twist(stamp, "agent_999", [1.0, 0.0, 0.0]),
                "stamp_future": convert.vector_to_twist(convert.ns_to_stamp(self.now_ns + 10**9), frame, [1.0, 0, 0])}
        for reason, msg in cmds.items():
            self.cmd.publish(msg)
            self.sent[f"{topics.cmd_vel(self.target)}:{reason}"] = 1
        self.cmd.publish(serialize_message(cmds["frame_id"])[:-5])
        self.sent[f"{topics.cmd_vel(self.target)}:malformed"] = 1


    def _attack_viewers(self):
        """Bytes with no stamp, and a stamp on the grid followed by garbage, on each topic."""
        if self.poses.get_subscription_count() < 1 or self.edges.get_subscription_count() < 1:
            return
        self._round += 1
        ns = self.now_ns - self.now_ns % 10_000_000  # on the grid of any rate dividing 100 Hz
        junk = b"\x00\x01\x00\x00" + convert.ns_to_stamp(ns).sec.to_bytes(4, "little") + \
            convert.ns_to_stamp(ns).nanosec.to_bytes(4, "little") + b"junk"
        for name, pub in (("poses", self.poses), ("edges", self.edges)):
            for data in (b"\x00\x01", junk):
                pub.publish(data)
                self.sent[f"{pub.topic_name}:malformed"] = self.sent.get(f"{pub.topic_name}:malformed", 0) + 1


if __name__ == "__main__":
    sys.exit(run_node(Rogue, sys.argv[1:]))
