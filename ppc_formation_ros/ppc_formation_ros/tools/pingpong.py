"""A two-process ping-pong over the system's own QoS and executor, for scripts/benchmark.py.

`python -m ppc_formation_ros.tools.pingpong pong` echoes /bench/ping to /bench/pong;
`round_trips(n)` (in the calling process) measures n round trips of a TwistStamped.
"""
from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from rclpy.task import Future

from ppc_formation_msgs_py import qos

from ..nodes.spin import run_node
from ..launcher.discovery import loopback_env
from ..launcher.environment import isolated_env, unique_domain


class Pong(Node):
    def __init__(self):
        super().__init__("pong")
        self.done = Future()
        self.pub = self.create_publisher(TwistStamped, "/bench/pong", qos.CONTROL)
        self.create_subscription(TwistStamped, "/bench/ping", self.pub.publish, qos.CONTROL)


def round_trips(n: int = 2000) -> dict:
    """Median and p99 round trip in microseconds, between this process and a fresh pong process."""
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor

    with unique_domain() as domain, tempfile.TemporaryDirectory(prefix="ppc_pingpong_") as tmp:
        # the transports of a run on this machine (UDP on 127.0.0.1), so that the ratio of a
        # lockstep step to this round trip compares like with like
        env = loopback_env(isolated_env(domain), Path(tmp) / "fastdds_profiles.xml", agents=0)
        pong = subprocess.Popen([sys.executable, "-m", "ppc_formation_ros.tools.pingpong", "pong"], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        import os

        old = dict(os.environ)
        os.environ.update(env)
        ctx = Context()
        rclpy.init(context=ctx)
        try:
            node = rclpy.create_node("ping", context=ctx)
            ex = EventsExecutor(context=ctx)
            ex.add_node(node)
            got = []
            pub = node.create_publisher(TwistStamped, "/bench/ping", qos.CONTROL)
            node.create_subscription(TwistStamped, "/bench/pong", lambda m: got.append(time.perf_counter()), qos.CONTROL)
            deadline = time.monotonic() + 30
            while (pub.get_subscription_count() < 1 or node.count_publishers("/bench/pong") < 1) and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.05)
            for _ in range(20):  # warm up until the reply path is matched
                got.clear()
                pub.publish(TwistStamped())
                t_end = time.monotonic() + 1.0
                while not got and time.monotonic() < t_end:
                    ex.spin_once(timeout_sec=0.01)
                if got:
                    break
            rtt = []
            msg = TwistStamped()
            for _ in range(n):
                got.clear()
                t0 = time.perf_counter()
                pub.publish(msg)
                while not got:
                    ex.spin_once(timeout_sec=1.0)
                rtt.append(got[0] - t0)
            ex.shutdown(timeout_sec=1.0)
            node.destroy_node()
        finally:
            ctx.try_shutdown()
            os.environ.clear()
            os.environ.update(old)
            pong.terminate()
            pong.wait(timeout=10)
    rtt.sort()
    return {"median_us": statistics.median(rtt) * 1e6, "p99_us": rtt[int(0.99 * (len(rtt) - 1))] * 1e6}


if __name__ == "__main__" and sys.argv[1:2] == ["pong"]:
    sys.exit(run_node(Pong, sys.argv[2:]))
