#!/usr/bin/env python3
"""Animate a recorded run from its bag alone: trajectories, edges coloured by funnel margin, the
time, and the funnel of the worst edge. Several bags are drawn side by side (e.g. two laws).

BAG_OR_RUN_DIR is a bag directory, its .mcap, or a run directory holding bag/. The output is a
.gif (matplotlib's PillowWriter) or an .mp4 (FFMpegWriter; needs ffmpeg).
"""
import argparse
import math
from pathlib import Path

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.bag.run import open_run_bag


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bags", nargs="+", metavar="BAG_OR_RUN_DIR", help="one or more bags (drawn side by side)")
    p.add_argument("--out", help="output .gif or .mp4 (default: BAG/../animation.gif of the first bag)")
    p.add_argument("--frames", type=int, default=100, help="number of frames (default %(default)s)")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second (default %(default)s)")
    p.add_argument("--dpi", type=int, default=70, help="resolution (default %(default)s)")
    args = p.parse_args(argv)
    bags = [open_run_bag(b) for b in args.bags]  # the bag tools' one check (BagError: exit 2, one line)
    if args.frames < 1 or args.dpi < 10 or not (math.isfinite(args.fps) and args.fps > 0):
        return cli.bad_input("--frames must be >= 1, --dpi >= 10 and --fps a finite number > 0")
    out = Path(args.out) if args.out else bags[0].path.parent / "animation.gif"
    if out.suffix.lower() not in (".gif", ".mp4"):
        return cli.bad_input(f"{out}: the output must end in .gif or .mp4")
    from ppc_formation_ros.analysis.animation import animate, writer_for  # matplotlib: only once the input is good
    from ppc_formation_ros.bag.run import trajectory_from_bag

    try:
        writer_for(out)
    except ValueError as err:
        return cli.bad_input(err)
    trajs = []
    for bag in bags:
        sc, traj, run = trajectory_from_bag(bag)
        print(f"{bag.path}: {sc.name}, {traj.meta['controller']} ({run.get('mode', '?')}, {sc.rate_hz:g} Hz), "
              f"{len(traj.t)} samples", flush=True)
        trajs.append(traj)
    n = animate(trajs, out, frames=args.frames, fps=args.fps, dpi=args.dpi, progress=lambda m: print(m, flush=True))
    print(f"wrote {out} ({n} frames, {out.stat().st_size / 1e6:.2f} MB)")
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
