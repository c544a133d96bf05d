#!/usr/bin/env python3
"""Replay a rosbag2 MCAP bag (ours or any) with each topic's recorded QoS, paced by log_time.

Like `ros2 bag play BAG [--rate X] [--loop] [--topics T ...] [--clock HZ]`. Ctrl-C stops it.
A broken bag, or one with no messages on the topics to play, exits 2 with one line before
anything is published.
"""
import argparse
import sys

from ppc_formation_ros import cli


def main(argv=None) -> int:
    import rclpy
    from rclpy.utilities import remove_ros_args

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("bag", help="bag directory or .mcap (a run directory's bag/ is found too)")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--topics", nargs="+", help="only these topics")
    p.add_argument("--clock", type=float, default=0.0, metavar="HZ",
                   help="publish /clock from the bag's time at HZ (the recorded /clock is left out)")
    p.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="before playing, wait until every topic has N matched subscribers")
    args = p.parse_args(remove_ros_args(argv))
    from ppc_formation_ros.bag.validate import open_bag
    from ppc_formation_ros.nodes.player import PlayerNode

    if not args.rate > 0:
        return cli.bad_input(f"--rate: must be > 0, got {args.rate}")
    if not args.clock >= 0:
        return cli.bad_input(f"--clock: must be >= 0, got {args.clock}")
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
        print(f"replayed {n} messages on {len(node.pubs)} topics from {bag.path}", flush=True)
    except KeyboardInterrupt:
        print("replay interrupted", flush=True)
        return 130
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(lambda: main(sys.argv[1:]))
