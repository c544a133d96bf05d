#!/usr/bin/env python3
"""List what is in a rosbag2 MCAP bag (ours or any): files, duration, each topic's type,
message count and QoS, and our run record if it has one. Like `ros2 bag info BAG`, it reads
the summary sections only; --check also reads every message, each chunk's CRC checked, and
compares the counts with the summary (for a bag copied from a robot, say).

Exit 0 (an empty bag too); 2 with one line for anything that is not a readable bag, and with
--check for a damaged chunk or counts that differ."""
import argparse

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.bag.info import info_lines
from ppc_formation_ros.bag.validate import check_messages, open_bag


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="bag directory, .mcap file, or run directory holding bag/")
    p.add_argument("--check", action="store_true",
                   help="also read every message, checking each chunk's CRC and the counts")
    args = p.parse_args(argv)
    bag = open_bag(args.bag)
    print("\n".join(info_lines(bag)), flush=True)
    if args.check:
        print(check_messages(bag, progress=lambda line: print(line, flush=True)).line())
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
