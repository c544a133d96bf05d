#!/usr/bin/env python3
"""The main demo.

1. The decentralized ROS 2 system in real time: one process per agent, each in its own randomly
   rotated frame, at 100 Hz, on a pentagon that the feasibility analysis passes at 100 Hz. It is
   recorded to a rosbag2 bag, and the demo prints the commands that replay, plot and animate it.
2. The paper's §6.2 comparison offline (pentagon, disturbance x1, x2, x4): PPC keeps the right
   shape at every level; the robust conventional law ends in the wrong (ambiguous, flipped)
   shape at x2 and x4, although its edge errors are small.
"""
import os
import sys
from pathlib import Path

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.analysis.run_output import write_run

ROOT = Path(__file__).resolve().parent.parent


def bag_commands(run_dir: Path) -> list[str]:
    """The commands that replay, plot and animate a recorded run, as a user would type them."""
    py = os.path.relpath(sys.executable) if Path(sys.executable).is_relative_to(Path.cwd()) else sys.executable
    scripts = os.path.relpath(ROOT / "scripts")
    return ["replay, plot and animate the recorded run from its bag alone:",
            f"  {py} {scripts}/replay_bag.py {run_dir}/bag          (or: ros2 bag play {run_dir}/bag)",
            f"  {py} {scripts}/plot_run.py {run_dir} --out {run_dir}/from_bag",
            f"  {py} {scripts}/animate_run.py {run_dir} --out {run_dir}/animation.gif"]


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="runs/demo", help="output directory (default: %(default)s)")
    p.add_argument("--no-ros", action="store_true", help="skip the real-time ROS 2 part")
    args = p.parse_args(argv)
    if not args.no_ros:
        from ppc_formation_ros.launcher import run_formation

        rt = load_scenario(ROOT / "config" / "pentagon_realtime.yaml").with_overrides(frame_seed=7)
        print(f"== 1. ROS 2, real time at {rt.rate_hz:g} Hz, {rt.n} agent processes in rotated frames, {rt.duration:g} s")
        run_dir = Path(args.out) / "ros_realtime"
        res = run_formation(rt, "realtime", run_dir, record=True)
        if res.exit_code != 0:
            return res.exit_code
        s = res.summary
        print(f"final shape error {s['final_shape_error']:.4f}, min funnel margin {s['min_funnel_margin']:.3f} "
              f"({'inside the funnel throughout' if s['min_funnel_margin'] > 0 else 'LEFT the funnel'}), "
              f"latency p50 {s['latency_p50_ms']:.2f} ms / p99 {s['latency_p99_ms']:.2f} ms, "
              f"real-time factor {s['real_time_factor']:.2f}")
        print(f"figures: {run_dir}/plots/*.png; the bag: {run_dir}/bag/")
        print("\n".join(bag_commands(run_dir)) + "\n")
        print("== 2. The paper's §6.2 table, offline (continuous time)")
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
