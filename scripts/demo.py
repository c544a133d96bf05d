#!/usr/bin/env python3
"""The main demo: the paper's §6.2 comparison (pentagon, disturbance x1, x2, x4), offline.

PPC keeps the right shape at every level; the robust conventional law ends in the wrong
(ambiguous, flipped) shape at x2 and x4, although its edge errors are small.
"""
import argparse
from pathlib import Path

from ppc_formation_ros import cli
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.run_io import write_run

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="runs/demo", help="output directory (default: %(default)s)")
    args = p.parse_args(argv)
    base = load_scenario(ROOT / "config" / "pentagon.yaml")
    print(f"{'law':<22}{'scale':>6}{'final shape error':>20}{'max |e| at end':>16}{'min funnel margin':>19}")
    for law, scales in (("conventional", (0.0,)), ("robust_conventional", (1.0, 2.0, 4.0)), ("ppc", (1.0, 2.0, 4.0))):
        for scale in scales:
            sc = base.with_overrides(law=law, disturbance_scale=scale)
            out = Path(args.out) / f"{law}_x{scale:g}"
            s = write_run(simulate(sc), out)
            print(f"{law:<22}{scale:>6g}{s['final_shape_error']:>20.4f}{s['final_max_abs_edge_error']:>16.4f}"
                  f"{s['min_funnel_margin']:>19.3f}")
    print(f"figures: {args.out}/<law>_x<scale>/plots/*.png (summary.json and trajectory.npz beside them)")
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
