#!/usr/bin/env python3
"""Re-run chosen rows of a Monte Carlo study (DIR/results.csv) through the real ROS 2 system in
lockstep, classify each world trajectory, and check that the class is the offline one. Each
re-run is appended to DIR/ros_rerun.jsonl, which the report shows. On a machine shared with other
ROS runs, hold their lock while it runs. Exit 0: every class agrees; 1: one differs."""
import sys
from pathlib import Path

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.core import study
from ppc_formation_ros.core.errors import ScenarioError
from ppc_formation_ros.study.remark import omega_examples
from ppc_formation_ros.study.report import Study, example_rows
from ppc_formation_ros.study.ros_rerun import rerun_rows


def chosen(st: Study, args) -> list[dict]:
    """The rows the filters select (from the report's examples with --examples), simulated ones only."""
    if args.examples:
        names = [f[0] for f in st.formations]
        rows = list(example_rows(st).values()) + list(omega_examples(st, names).values())
    else:
        rows = st.rows
    keep = [r for r in rows if (args.formation is None or args.formation in (r["formation"], r["name"]))
            and (args.scale is None or r["scale"] == args.scale) and (args.draw is None or int(r["draw"]) == args.draw)
            and (args.law is None or r["law"] == args.law)
            and (args.disturbance_scale is None or r["disturbance_scale"] == args.disturbance_scale)
            and (args.duration is None or r["duration"] == args.duration) and r["simulated"] == "True"]
    return list({tuple(str(r[k]) for k in study.KEY_FIELDS): r for r in keep}.values())


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    p.add_argument("dir", help="the study's output directory (DIR/results.csv)")
    p.add_argument("--examples", action="store_true",
                   help="the report's rows: one per class, and each law's deepest Omega_F start that ends in the wrong shape")
    p.add_argument("--formation", help="only rows of this formation (its config or its name)")
    p.add_argument("--scale", help="only rows of this scale label")
    p.add_argument("--draw", type=int, help="only rows of this draw index")
    p.add_argument("--law", choices=study.STUDY_LAWS, help="only rows of this law")
    p.add_argument("--disturbance-scale", type=float, help="only rows of this disturbance scale")
    p.add_argument("--duration", type=float, help="only rows of this horizon")
    p.add_argument("--max-rows", type=int, default=8, help="refuse a selection of more rows (default: %(default)s)")
    p.add_argument("--runs", default="runs/monte_carlo_ros", help="where the runs go (default: %(default)s)")
    p.add_argument("--no-record", action="store_true", help="do not append to DIR/ros_rerun.jsonl")
    args = p.parse_args(argv)
    try:
        st = Study(Path(args.dir))
    except (ValueError, FileNotFoundError) as exc:
        raise ScenarioError(args.dir, str(exc)) from None
    rows = chosen(st, args)
    if not rows:
        raise ScenarioError("selection", "no simulated row of DIR/results.csv matches")
    if len(rows) > args.max_rows:
        raise ScenarioError("selection", f"{len(rows)} rows match, more than --max-rows {args.max_rows}")
    print(f"re-running {len(rows)} rows through ROS in lockstep", file=sys.stderr, flush=True)
    try:
        records = rerun_rows(rows, Path(args.runs), out=None if args.no_record else Path(args.dir))
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return cli.EXIT_FAILED
    agree = sum(r["agree"] for r in records)
    print(f"{agree} of {len(records)} classes agree with the offline rows", file=sys.stderr)
    return cli.EXIT_OK if agree == len(records) else cli.EXIT_FAILED


if __name__ == "__main__":
    cli.run_main(main)
