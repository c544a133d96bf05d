"""A CPU hog for the overload test: once the run's /clock reaches `start` s, it takes one CPU
(`cpu`) at SCHED_FIFO `priority`, the control loop's own, busy for `seconds` of wall time, so that
the run's processes are left the other CPU. It writes a JSON file of what it did."""
import json
import os
import signal
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg


class Hog(Node):
    def __init__(self):
        super().__init__("cpu_hog")
        self.start = self.declare_parameter("start", 1.0).value
        self.seconds = self.declare_parameter("seconds", 3.0).value
        self.cpu = self.declare_parameter("cpu", 1).value
        self.priority = self.declare_parameter("priority", 50).value
        self.out = self.declare_parameter("output", "").value
        self.child = None
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)
        self.create_subscription(ClockMsg, "/clock", self.on_clock, qos)

    def on_clock(self, msg):
        now = msg.clock.sec + msg.clock.nanosec * 1e-9
        if self.child is None and now >= self.start:
            self.child = os.fork()
            if self.child == 0:  # the child holds no ROS state it could clean up: it only burns, and exits
                try:
                    self.burn()
                finally:
                    os._exit(0)
            with open(self.out, "w") as fh:
                json.dump({"started_at": now, "pid": self.child}, fh)

    def burn(self):
        # a stopped run signals the hog's process group: the default actions end the child at
        # once (rclpy's handlers would unwind it into the parent's node, which a fork cannot
        # destroy: it blocked there forever)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.sched_setaffinity(0, {self.cpu})
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
        end = time.monotonic() + self.seconds
        while time.monotonic() < end:
            pass


def main():
    rclpy.init(args=sys.argv)
    node = Hog()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
