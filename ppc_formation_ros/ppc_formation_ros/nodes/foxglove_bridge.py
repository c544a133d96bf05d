"""The Foxglove bridge node behind the launcher's `--foxglove [PORT]`: every topic of the run,
live, to the Foxglove app over its WebSocket protocol, served by `foxglove-sdk` (PyPI).

It discovers the topics from the graph as the recorder does, subscribes with `raw=True`, and
logs the CDR bytes as received, never re-encoded, on one Foxglove channel per topic: message
encoding `cdr`, schema encoding `ros2msg` with the same concatenated definition a bag carries
(bag/schema.py). The log time is the wall-clock receive time. The launcher counts it among the
world's extra subscribers, so it streams a run from its first step.
"""
from __future__ import annotations

import time

import foxglove
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from ..bag.schema import message_class, ros2msg_schema
from .params import declare, reject_changes
from .spin import NodeFailed, exit_process, run_node


class FoxgloveBridgeNode(Node):
    def __init__(self, **kwargs):
        super().__init__("foxglove_bridge", **kwargs)
        self.done = Future()
        self.failure = None
        port = declare(self, "port", 8765, "WebSocket port", min_value=1, max_value=65535)
        host = declare(self, "host", "127.0.0.1", "address to listen on")
        name = declare(self, "name", "ppc-formation", "server name shown by Foxglove")
        reject_changes(self)
        self.fox_context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.fox_context)
        except Exception as err:  # the SDK raises its own error types, e.g. for a port in use
            raise NodeFailed(f"cannot serve on {host}:{port}: {err}", code=1) from None
        self.channels = {}
        self.subs = {}
        self.forwarded = 0
        self.create_timer(0.05, self._discover, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"Foxglove WebSocket server on ws://{host}:{self.server.port}")

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs:
                continue
            infos = [i for i in self.get_publishers_info_by_topic(topic) if i.node_name != self.get_name()]
            if not infos:
                continue
            type_name = types[0]
            schema = foxglove.Schema(name=type_name, encoding="ros2msg", data=ros2msg_schema(type_name).encode())
            self.channels[topic] = channel = foxglove.Channel(topic, schema=schema, message_encoding="cdr",
                                                              context=self.fox_context)
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                 reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                                 durability=DurabilityPolicy.VOLATILE)
            self.subs[topic] = self.create_subscription(
                message_class(type_name), topic, lambda data, c=channel: self._forward(c, data), profile, raw=True)

    def _forward(self, channel, data: bytes) -> None:
        channel.log(bytes(data), log_time=time.time_ns())
        self.forwarded += 1

    def on_shutdown(self) -> None:
        self.server.stop()
        print(f"[foxglove_bridge] forwarded {self.forwarded} messages on {len(self.channels)} topics", flush=True)


def main(args=None):
    exit_process(run_node(FoxgloveBridgeNode, args))


if __name__ == "__main__":
    main()
