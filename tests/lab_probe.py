"""A test probe of the lab interface: it reads every robot's /<robot>/pose (and /clock), which the
world waits for, and writes the topics the node /world publishes and subscribes, from the live
graph, to a JSON file once they are all up; it ends once the run has begun (its first /clock)."""
import json
import sys

from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg

from ppc_formation_msgs_py import qos, topics
from ppc_formation_ros.nodes.params import declare
from ppc_formation_ros.nodes.spin import run_node


class LabProbe(Node):
    def __init__(self):
        super().__init__("lab_probe")
        self.done = Future()
        self.names = declare(self, "robots", ["robot_1"], "the robots' names")
        self.out = declare(self, "output", "", "json")
        for name in self.names:
            self.create_subscription(PoseStamped, topics.robot_pose(name), lambda msg: None, qos.CONTROL)
        self.clocked = False
        self.create_subscription(ClockMsg, topics.CLOCK, self._on_clock, qos.CLOCK)
        self.create_timer(0.02, self._look, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_clock(self, _msg):
        self.clocked = True

    def _look(self):
        if self.done.done() or not self.clocked or ("world", "/") not in self.get_node_names_and_namespaces():
            return
        pubs = dict(self.get_publisher_names_and_types_by_node("world", "/"))
        subs = dict(self.get_subscriber_names_and_types_by_node("world", "/"))
        if {topics.robot_pose(r) for r in self.names} <= set(pubs) and \
                {topics.robot_cmd_vel(r) for r in self.names} <= set(subs):
            with open(self.out, "w") as fh:
                json.dump({"publishes": pubs, "subscribes": subs}, fh)
            self.done.set_result(0)


if __name__ == "__main__":
    sys.exit(run_node(LabProbe, sys.argv[1:]))
