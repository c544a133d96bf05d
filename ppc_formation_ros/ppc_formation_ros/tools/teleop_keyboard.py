"""Keyboard teleop of the formation's centroid, as teleop_twist_keyboard does for a robot:
scripts/teleop.py and the `teleop` entry point publish geometry_msgs/Twist on
/formation/cmd_vel (world frame), which the leader of a real-time run takes as v_d.

Keys (the teleop_twist_keyboard layout, read as directions in the world's x-y plane):

       u    i    o          i / ,  : +y / -y        j / l : -x / +x
       j    k    l          u o m . : the diagonals
       m    ,    .          k or space : stop        q / z : speed x1.1 / x0.9
                            t / b (3D): +z / -z       Ctrl-C : quit

It publishes the current command at --rate Hz, so the leader's commands never go stale while
it runs; when it stops, the leader falls back to the scenario's v_d after its teleop_timeout.
"""
from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass

import numpy as np

from ..cli import common as cli

#: key -> unit direction (x, y, z) in the world frame
KEYS = {"i": (0, 1, 0), ",": (0, -1, 0), "j": (-1, 0, 0), "l": (1, 0, 0),
        "u": (-1, 1, 0), "o": (1, 1, 0), "m": (-1, -1, 0), ".": (1, -1, 0),
        "t": (0, 0, 1), "b": (0, 0, -1), "k": (0, 0, 0), " ": (0, 0, 0)}
SPEED_KEYS = {"q": 1.1, "z": 0.9}


@dataclass
class Command:
    direction: tuple = (0.0, 0.0, 0.0)
    speed: float = 0.3

    @property
    def velocity(self) -> np.ndarray:
        d = np.asarray(self.direction, dtype=float)
        norm = np.linalg.norm(d)
        return d / norm * self.speed if norm > 0 else np.zeros(3)


def on_key(cmd: Command, key: str, max_speed: float) -> Command:
    """The command after one key press (unknown keys change nothing)."""
    if key in KEYS:
        return Command(KEYS[key], cmd.speed)
    if key in SPEED_KEYS:
        return Command(cmd.direction, min(max_speed, cmd.speed * SPEED_KEYS[key]))
    return cmd


def _read_key(timeout: float) -> str | None:
    import select

    ready, _, _ = select.select([sys.stdin], [], [], timeout)
    return sys.stdin.read(1) if ready else None


def main(argv=None) -> int:
    p = cli.ArgumentParser(prog="teleop", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--domain", type=int, help="ROS_DOMAIN_ID of the run (the launcher prints it); "
                   "discovery is then limited to this machine, as the launcher's")
    p.add_argument("--speed", type=float, default=0.3, help="initial speed in m/s (default %(default)s)")
    p.add_argument("--max-speed", type=float, default=2.0, help="q never goes above this (default %(default)s)")
    p.add_argument("--rate", type=float, default=10.0, help="publishing rate in Hz (default %(default)s)")
    args = p.parse_args(argv)
    for name, value in (("--speed", args.speed), ("--max-speed", args.max_speed), ("--rate", args.rate)):
        if not np.isfinite(value) or value <= 0:
            return cli.bad_input(f"{name}: must be a finite number > 0, got {value}")
    if args.domain is not None:
        if not 0 <= args.domain <= 232:
            return cli.bad_input(f"--domain: must be in 0..232, got {args.domain}")
        from ..launcher.environment import isolated_env

        os.environ.update(isolated_env(args.domain))
    if not sys.stdin.isatty():
        return cli.bad_input("teleop reads single key presses: run it in a terminal")
    import termios
    import tty

    import rclpy
    from geometry_msgs.msg import Twist

    from ppc_formation_msgs_py import topics

    rclpy.init()
    node = rclpy.create_node("teleop_keyboard")
    pub = node.create_publisher(Twist, topics.FORMATION_CMD_VEL, 10)
    cmd = Command(speed=min(args.speed, args.max_speed))
    old = termios.tcgetattr(sys.stdin)
    print(__doc__.split("\n\n", 1)[1], flush=True)
    try:
        tty.setcbreak(sys.stdin.fileno())
        shown = None
        while True:
            key = _read_key(1.0 / args.rate)
            if key == "\x03":
                break
            if key is not None:
                cmd = on_key(cmd, key, args.max_speed)
            v = cmd.velocity
            msg = Twist()
            msg.linear.x, msg.linear.y, msg.linear.z = (float(x) for x in v)
            pub.publish(msg)
            if shown is None or not np.array_equal(shown, v):
                shown = v
                print(f"\rv_d = [{v[0]:+.2f}, {v[1]:+.2f}, {v[2]:+.2f}] m/s (speed {cmd.speed:.2f})   ", end="", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        termios.tcsetattr(sys.stdin, termios.TCSADRAIN, old)
        if rclpy.ok():  # a SIGINT may have shut the context down already
            pub.publish(Twist())  # stop
        node.destroy_node()
        rclpy.try_shutdown()
        print()
    return cli.EXIT_OK


def entry_point() -> None:
    cli.run_main(main)
