#!/usr/bin/env python3
"""Draw the paper's figures and write summary.json from a recorded bag alone (no live system).

BAG_OR_RUN_DIR is a bag directory, its .mcap, or a run directory holding bag/. The bag must be
one of ours (it carries the scenario); a broken or foreign bag exits 2 with one line.
"""
from pathlib import Path

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.bag.run import open_run_bag, trajectory_from_bag
from ppc_formation_ros.analysis.run_output import write_run


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    p.add_argument("bag", help="bag directory, .mcap file, or run directory")
    p.add_argument("--out", help="output directory (default: BAG/../from_bag)")
    args = p.parse_args(argv)
    bag = open_run_bag(args.bag)  # BagError: exit 2, nothing written
    out = Path(args.out) if args.out else bag.path.parent / "from_bag"
    sc, traj, run = trajectory_from_bag(bag)
    s = write_run(traj, out)
    print(f"{s['scenario']} ({run.get('mode', '?')}, {s['rate_hz']:g} Hz, {s['steps']} steps) from {bag.path}: "
          f"final shape error {s['final_shape_error']:.3g}, min funnel margin {s['min_funnel_margin']:.3g}")
    print(f"wrote {out}/summary.json, {out}/trajectory.npz, {out}/plots/")
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
