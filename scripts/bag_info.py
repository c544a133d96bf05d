#!/usr/bin/env python3
"""List what is in a rosbag2 MCAP bag (ours or any): files, duration, each topic's type,
message count and QoS, and our run record if it has one. Like `ros2 bag info BAG`.

Exit 0 (an empty bag too); 2 with one line for anything that is not a readable bag."""
import argparse

from ppc_formation_ros import cli
from ppc_formation_ros.bag.info import info_lines
from ppc_formation_ros.bag.validate import open_bag


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="bag directory, .mcap file, or run directory holding bag/")
    args = p.parse_args(argv)
    print("\n".join(info_lines(open_bag(args.bag))))
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
