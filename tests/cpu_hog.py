"""A CPU hog for the overload test: once the run's /clock reaches `start` s, it takes one CPU
(`cpu`) at SCHED_FIFO `priority`, the control loop's own, busy for `seconds` of wall time, so that
the run's processes are left the other CPU. It writes a JSON file of what it did."""
import json
import os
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
            if self.child == 0:
                self.burn()
            with open(self.out, "w") as fh:
                json.dump({"started_at": now, "pid": self.child}, fh)

    def burn(self):
        os.sched_setaffinity(0, {self.cpu})
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
        end = time.monotonic() + self.seconds
        while time.monotonic() < end:
            pass
        os._exit(0)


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
