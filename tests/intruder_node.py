"""An intruder for the trust tests: a plain rclpy node, none of our code, that steers a robot.

From `start` s of the run's sim time on, it publishes geometry_msgs/TwistStamped on `topic`
(default /agent_2/cmd_vel) after every /clock it hears, stamped one control period ahead of that
clock, with linear = (`speed`, 0, 0). It writes a JSON file when the clock reaches `until`, or
when the run's clock stops (the world's end): the sim time at which its writer first matched a
reader, and how many commands it sent.
"""
import json
import sys

import rclpy
from geometry_msgs.msg import TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg

RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


class Intruder(Node):
    def __init__(self):
        super().__init__("intruder")
        self.topic = self.declare_parameter("topic", "/agent_2/cmd_vel").value
        self.frame = self.declare_parameter("frame", "agent_2").value
        self.period = self.declare_parameter("period", 0.01).value
        self.speed = self.declare_parameter("speed", 0.5).value
        self.start = self.declare_parameter("start", 1.0).value
        self.until = self.declare_parameter("until", 1e9).value
        self.out = self.declare_parameter("output", "").value
        self.pub = None
        self.now = 0.0
        self.matched_at = None
        self.sent = 0
        self.last_clock = None
        self.create_subscription(ClockMsg, "/clock", self.on_clock, RELIABLE)
        self.create_timer(0.2, self.check_end, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.written = False
        self.quiet = 0

    def on_clock(self, msg):
        self.now = msg.clock.sec + msg.clock.nanosec * 1e-9
        self.quiet = 0
        if self.pub is None and self.now >= self.start:
            events = PublisherEventCallbacks(matched=self.on_matched)
            self.pub = self.create_publisher(TwistStamped, self.topic, RELIABLE, event_callbacks=events)
        if self.pub is None or self.now >= self.until:
            return
        cmd = TwistStamped()
        ahead = round((self.now + self.period) * 1e9)
        cmd.header.stamp.sec, cmd.header.stamp.nanosec = divmod(ahead, 10 ** 9)
        cmd.header.frame_id = self.frame
        cmd.twist.linear.x = float(self.speed)
        self.pub.publish(cmd)
        self.sent += 1

    def on_matched(self, status):
        if self.matched_at is None and status.current_count > 0:
            self.matched_at = self.now

    def check_end(self):
        self.quiet += 1
        if self.now >= self.until or (self.pub is not None and self.quiet > 10):
            self.write()

    def write(self):
        if self.written or not self.out:
            return
        self.written = True
        with open(self.out, "w") as fh:
            json.dump({"matched_at": self.matched_at, "sent": self.sent}, fh)


def main():
    rclpy.init(args=sys.argv)
    node = Intruder()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.write()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
