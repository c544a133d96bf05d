"""The player node behind scripts/replay_bag.py and the `player` entry point: republish a
rosbag2 MCAP bag (ours or any), each topic with its recorded QoS, paced by log_time, raw CDR
bytes as recorded; optionally /clock from the bag's time (recorded /clock is then left out), as
`ros2 bag play --clock`.

Like `ros2 bag play BAG [--rate X] [--loop] [--topics T ...] [--clock HZ]`. Ctrl-C stops it.
"""
from __future__ import annotations

import sys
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
            first = ti.profiles[0] if isinstance(ti.profiles, list) and ti.profiles else None
            profile = rclpy_profile(first) if isinstance(first, dict) else qos.STATE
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

    def wait_for_acks(self, timeout: float) -> bool:
        """Before exiting: wait until reliable subscribers have every message (a player that
        exits right after its last publish can lose it: seen once on a loaded machine)."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout
        return all(p.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic())))
                   for p in self.pubs.values())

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


def main(argv=None) -> int:
    import argparse

    import rclpy
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    from ..cli import common as cli
    from ..bag.validate import open_bag

    argv = sys.argv[1:] if argv is None else argv
    p = cli.ArgumentParser(prog="player", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="bag directory or .mcap (a run directory's bag/ is found too)")
    p.add_argument("--rate", type=cli.positive, default=1.0, help="playback speed factor")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--topics", nargs="+", help="only these topics")
    p.add_argument("--clock", type=cli.non_negative, default=0.0, metavar="HZ",
                   help="publish /clock from the bag's time at HZ (the recorded /clock is left out)")
    p.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="before playing, wait until every topic has N matched subscribers")
    args = p.parse_args(remove_ros_args(argv))
    bag = open_bag(args.bag, topics=args.topics, messages=True, types=True)  # BagError: exit 2
    rclpy.init(args=argv)
    node = None
    try:
        node = PlayerNode(bag, set(args.topics) if args.topics else None, args.clock)
        if args.wait_for_subscribers:
            missing = node.wait_for_subscribers(args.wait_for_subscribers, 60.0)
            if missing:
                print(f"error: no subscribers on {', '.join(missing)} after 60 s", file=sys.stderr)
                return cli.EXIT_FAILED
        n = node.play(args.rate, args.loop)
        node.wait_for_acks(10.0)
        print(f"replayed {n} messages on {len(node.pubs)} topics from {bag.path}", flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        print("replay interrupted", flush=True)
        return 130
    except RCLError:
        if rclpy.ok():
            raise
        print("replay interrupted", flush=True)  # SIGINT shut the context down mid-publish
        return 130
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return cli.EXIT_OK


def entry_point() -> None:
    from ..cli import common as cli

    cli.run_main(main)
