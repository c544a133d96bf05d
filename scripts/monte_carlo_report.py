#!/usr/bin/env python3
"""Regenerate the Monte Carlo report (docs/monte_carlo.md and its PNG) from DIR/results.csv."""
import sys
import time
from pathlib import Path

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.core.errors import ScenarioError
from ppc_formation_ros.study.report import report
from ppc_formation_ros.study.runner import RESULTS


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    p.add_argument("dir", help="the study's output directory (DIR/results.csv)")
    p.add_argument("--out", default="docs/monte_carlo.md", help="Markdown report (default: %(default)s)")
    p.add_argument("--plot", default="docs/monte_carlo_wrong_shape.png", help="PNG (default: %(default)s)")
    args = p.parse_args(argv)
    results = Path(args.dir) / RESULTS
    if not results.is_file() or results.stat().st_size == 0:
        raise ScenarioError(str(results), "not found or empty: run scripts/monte_carlo.py first")
    t0 = time.perf_counter()
    cmd = f"scripts/monte_carlo_report.py {args.dir}"
    if args.out != p.get_default("out") or args.plot != p.get_default("plot"):
        cmd += f" --out {args.out} --plot {args.plot}"
    try:
        report(Path(args.dir), Path(args.out), Path(args.plot), cmd)
    except ValueError as exc:
        raise ScenarioError(str(results), str(exc)) from None
    print(f"wrote {args.out} and {args.plot} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
