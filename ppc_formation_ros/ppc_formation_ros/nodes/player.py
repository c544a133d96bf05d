"""The player node behind scripts/replay_bag.py: republish a rosbag2 MCAP bag (ours or any),
each topic with its recorded QoS, paced by log_time, raw CDR bytes as recorded; optionally
/clock from the bag's time (recorded /clock is then left out), as `ros2 bag play --clock`."""
from __future__ import annotations

import time

from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from ppc_formation_msgs_py import convert, qos, topics

from ..bag import reader
from ..bag.qos_yaml import rclpy_profile
from ..bag.schema import message_class


class PlayerNode(Node):
    def __init__(self, bag, only_topics=None, clock_hz: float = 0.0):
        super().__init__("player", start_parameter_services=False)
        self.bag = bag
        info = reader.topics(bag)
        self.topic_names = [t for t in info if (not only_topics or t in only_topics)
                            and not (clock_hz > 0 and t == topics.CLOCK)]
        self.pubs = {}
        for name in self.topic_names:
            ti = info[name]
            profile = rclpy_profile(ti.profiles[0]) if ti.profiles else qos.STATE
            self.pubs[name] = self.create_publisher(message_class(ti.type), name, profile)
        self.clock_hz = clock_hz
        self.clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, qos.CLOCK) if clock_hz > 0 else None

    def wait_for_subscribers(self, count: int, timeout: float) -> list[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            missing = [t for t, p in self.pubs.items() if p.get_subscription_count() < count]
            if not missing:
                return []
            time.sleep(0.02)
        return missing

    def play(self, rate: float = 1.0, loop: bool = False, progress=print) -> int:
        """Publish every message at its log_time / rate; return the number published."""
        published = 0
        while True:
            start_wall = time.monotonic()
            start_log = None
            next_clock = 0.0
            last_progress = start_wall
            for topic, _, data, log_ns, _ in reader.messages(self.bag, self.topic_names):
                if start_log is None:
                    start_log = log_ns
                due = start_wall + (log_ns - start_log) / 1e9 / rate
                while True:
                    now = time.monotonic()
                    if self.clock_pub is not None and now >= next_clock:
                        bag_ns = start_log + int((now - start_wall) * rate * 1e9)
                        self.clock_pub.publish(ClockMsg(clock=convert.ns_to_stamp(min(bag_ns, log_ns))))
                        next_clock = now + 1.0 / self.clock_hz
                    if now >= due:
                        break
                    time.sleep(min(due - now, 0.001 if self.clock_pub is None else 1.0 / self.clock_hz))
                self.pubs[topic].publish(data)
                published += 1
                if now - last_progress >= 2.0:
                    last_progress = now
                    progress(f"[replay] bag time {(log_ns - start_log) / 1e9:8.3f} s, {published} messages")
            if not loop:
                return published
