"""Stand-in agents for the start-up tests: one node plays all `n` agents of a lockstep run, but
creates their endpoints only `join_after` s after it saw the world (a long discovery), and answers
step 0 only `first_answer_after` s after it arrived (Algorithm 1 on a hundred processes sharing
two cores). Every later step it answers at once. Every answer is a zero velocity, stamped and
framed as an agent's own, from a node of agent i's own name (nodes/trust.py)."""
import sys

from geometry_msgs.msg import TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2

from ppc_formation_msgs_py import convert, frames, qos, raw, topics
from ppc_formation_ros.nodes.params import declare
from ppc_formation_ros.nodes.spin import run_node


class LateAgents(Node):
    def __init__(self):
        super().__init__("late_agents")
        self.done = Future()
        self.n = declare(self, "n", 1, "agents to play")
        self.m = declare(self, "m", 2, "dimension")
        self.join_after = declare(self, "join_after", 4.0, "s after the world appears before the endpoints are created")
        self.first_after = declare(self, "first_answer_after", 1.0, "s between step 0's arrival and its answers")
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.codecs = [raw.TwistCodec(frames.agent_frame(i), self.m) for i in range(1, self.n + 1)]
        self.pubs = []
        self.step0 = []  # the agents whose step 0 waits
        self.answered0 = False
        self._seen = self.create_timer(0.05, self._world_seen, clock=self.steady)

    def _world_seen(self):
        """join_after counts from when the world's /clock publisher is discovered (it exists
        before the world starts counting its own wait)."""
        if self.count_publishers(topics.CLOCK) < 1:
            return
        self._seen.cancel()
        self._join = self.create_timer(self.join_after, self._create, clock=self.steady)

    def _create(self):
        self._join.cancel()
        self.get_logger().info(f"creating the endpoints of {self.n} agents")
        for i in range(1, self.n + 1):
            # each command writer belongs to a node named as agent i's own, as the world trusts
            stand_in = Node("agent", namespace=topics.agent_namespace(i), context=self.context)
            self.pubs.append(stand_in.create_publisher(TwistStamped, topics.cmd_vel(i), qos.CONTROL))
            self.create_subscription(PointCloud2, topics.neighbors(i), lambda msg, a=i - 1: self._on_meas(a, msg),
                                     qos.CONTROL)
            self.create_subscription(ClockMsg, topics.CLOCK, lambda msg: None, qos.CLOCK)  # one per agent, as agents do

    def _on_meas(self, a, msg):
        ns = convert.stamp_to_ns(msg.header.stamp)
        if ns > 0 or self.answered0:  # a later step, or a step 0 that came after the others were answered
            return self._answer(a, ns)
        self.step0.append(a)
        if len(self.step0) == 1:
            self.get_logger().info(f"step 0 arrived: answering it in {self.first_after:g} s")
            self._first = self.create_timer(self.first_after, self._answer_step0, clock=self.steady)

    def _answer_step0(self):
        self._first.cancel()
        self.answered0 = True
        for a in self.step0:
            self._answer(a, 0)
        self.get_logger().info(f"answered step 0 for {len(self.step0)} agents")

    def _answer(self, a, ns):
        self.pubs[a].publish(self.codecs[a].encode(ns, (0.0,) * self.m))


if __name__ == "__main__":
    sys.exit(run_node(LateAgents, sys.argv[1:]))
