#!/usr/bin/env python3
"""Offline simulation of a scenario: writes DIR/summary.json, DIR/trajectory.npz, DIR/plots/.

Exit codes: 0 a run that stayed in the law's domain; 2 bad input; 3 the run left it (a non-finite
state, or an edge past its sensing or inside its collision radius: the outputs hold the steps up
to there, as a ROS run that stopped its robots would)."""
import sys

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.core.feasibility import robot_feasibility
from ppc_formation_ros.core.metrics import left_domain
from ppc_formation_ros.core.simulate import FunnelExit, simulate
from ppc_formation_ros.analysis.check import robot_warning
from ppc_formation_ros.analysis.run_output import write_run
from ppc_formation_ros.plants import make_plant


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    cli.add_scenario_args(p)
    p.add_argument("--out", default="runs/simulate", help="output directory (default: %(default)s)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    args = p.parse_args(argv)
    sc = cli.scenario_from_args(args)
    plant = make_plant(sc)
    try:
        traj = simulate(sc, plant)
    except FunnelExit as err:
        print(f"the control loop was lost: {err}", file=sys.stderr)
        return cli.EXIT_LOOP_LOST
    lost = left_domain(sc, traj.q)
    if lost is not None:
        traj = traj.head(lost[0])
    s = write_run(traj, args.out, plots=not args.no_plots)
    rate = f" at {s['rate_hz']:g} Hz" if s["rate_hz"] else ""
    print(f"{s['scenario']}: {s['controller']} ({s['method']}{rate}), disturbance x{s['disturbance_scale']:g}, "
          f"{s['duration_s']:g} s: final shape error {s['final_shape_error']:.3g}, "
          f"min funnel margin {s['min_funnel_margin']:.3g}, wall {s['wall_time_s']:.2f} s")
    if "saturated_steps" in s:
        print(f"{s['robot']} (d = {s['projection_distance']:.4g} m) on the {s.get('plant', 'kinematic')} plant: "
              f"saturated steps per agent {s['saturated_steps']}")
    if (warning := robot_warning(robot_feasibility(sc))) is not None:
        print(warning)
    print(f"wrote {args.out}/summary.json, {args.out}/trajectory.npz" + ("" if args.no_plots else f" and figures in {args.out}/plots/"))
    if lost is not None:
        print(f"the control loop was lost at t = {traj.t[-1]:.6g} s: {lost[1]}; the outputs stop there",
              file=sys.stderr)
        return cli.EXIT_LOOP_LOST
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
