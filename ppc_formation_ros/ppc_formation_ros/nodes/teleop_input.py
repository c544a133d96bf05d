"""The leader's teleop input: /formation/cmd_vel (geometry_msgs/Twist, world frame) as v_d.

In a real-time run the leader takes the latest valid Twist as the formation's desired velocity.
When none has arrived for `teleop_timeout` seconds (wall clock), it falls back to the
scenario's v_d(t) (`teleop_fallback: scenario`) or to zero (`zero`). A Twist with a non-finite
value, a speed above `teleop_max_speed` or a z component in 2D is dropped, never applied, and
reported on /diagnostics (a WARN status named `leader/teleop`) and in the log. The v_d it gives
changes by at most `teleop_max_accel` m/s per second of sim time (core/reference.py), also when
it switches between commands and the fallback.
"""
from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist
from rclpy.node import Node

from ppc_formation_msgs_py import convert, qos, topics

from ..core.reference import slew_limit
from .params import declare
from .spin import NodeFailed

FALLBACKS = ("scenario", "zero")


class CmdVelInput:
    def __init__(self, node: Node, m: int, timeout_s: float, fallback: str, max_speed: float, max_accel: float):
        self.node, self.m = node, m
        self.timeout_s, self.fallback, self.max_speed, self.max_accel = timeout_s, fallback, max_speed, max_accel
        self._out = self._out_t = None  # the last v_d given, and its sim time
        self.velocity = None
        self.received_at = -np.inf
        self.accepted = self.dropped = 0
        self._active = False
        self.diag_pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)
        node.create_subscription(Twist, topics.FORMATION_CMD_VEL, self._on_twist, qos.TELEOP)

    @classmethod
    def from_parameters(cls, node: Node, m: int):
        """Declare the teleop parameters; the input if `teleop` is true, else None."""
        on = declare(node, "teleop", False, "take /formation/cmd_vel (world-frame Twist) as v_d (realtime runs)")
        timeout = declare(node, "teleop_timeout", 0.5, "s after the last command before falling back", min_value=0.0)
        fallback = declare(node, "teleop_fallback", "scenario", f"v_d without fresh commands: one of {', '.join(FALLBACKS)}")
        vmax = declare(node, "teleop_max_speed", 2.0, "commands faster than this (m/s) are dropped", min_value=0.0)
        amax = declare(node, "teleop_max_accel", 1.0, "v_d changes by at most this many m/s per s", min_value=0.0)
        if fallback not in FALLBACKS:
            raise NodeFailed(f"teleop_fallback: must be one of {list(FALLBACKS)}, got {fallback!r}", code=2)
        if on:
            node.get_logger().info(f"teleop: {topics.FORMATION_CMD_VEL} as v_d, stale after {timeout:g} s "
                                   f"(then the {fallback} v_d), at most {vmax:g} m/s and {amax:g} m/s^2")
        return cls(node, m, timeout, fallback, vmax, amax) if on else None

    def _on_twist(self, msg: Twist) -> None:
        try:
            v = convert.twist_to_velocity(msg, self.m, self.max_speed)
        except ValueError as err:
            self.dropped += 1
            self._report(msg, str(err))
            return
        self.velocity, self.received_at = v, time.monotonic()
        self.accepted += 1

    def v_d(self, t: float, scenario_v_d) -> np.ndarray:
        """The desired velocity at sim time t: the fresh command, else the fallback, each
        approached at most at teleop_max_accel."""
        fresh = self.velocity is not None and time.monotonic() - self.received_at <= self.timeout_s
        if fresh != self._active:
            self._active = fresh
            self.node.get_logger().info(f"t = {t:.3f} s: teleop " + (
                "commands active" if fresh else f"commands stale: back to the {self.fallback} v_d"))
        if fresh:
            target = self.velocity
        else:
            target = scenario_v_d(t) if self.fallback == "scenario" else np.zeros(self.m)
        if self._out is None:
            out = np.asarray(target, dtype=float)
        else:
            out = slew_limit(self._out, target, self.max_accel * max(0.0, t - self._out_t))
        self._out, self._out_t = out, t
        return out

    def _report(self, msg: Twist, reason: str) -> None:
        self.node.get_logger().warning(f"dropped a {topics.FORMATION_CMD_VEL} command: {reason}")
        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        lin = msg.linear
        st = DiagnosticStatus(level=DiagnosticStatus.WARN, name="leader/teleop", hardware_id="leader",
                              message=f"dropped {topics.FORMATION_CMD_VEL}: {reason}")
        st.values = [KeyValue(key=k, value=repr(float(v))) for k, v in (("linear.x", lin.x), ("linear.y", lin.y),
                                                                       ("linear.z", lin.z))]
        st.values.append(KeyValue(key="dropped", value=str(self.dropped)))
        arr.status.append(st)
        self.diag_pub.publish(arr)
