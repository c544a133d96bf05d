#!/usr/bin/env python3
"""Check a scenario: rigidity (with margin), radii, Algorithm 1 bounds per edge, admissibility;
with --rate, the sampled-data feasibility (loop stability and funnel width vs disturbance),
under the channel's delay and loss (--delay-ms, --jitter-ms, --loss-pct; default: the
scenario's `channel:` section and no loss).

For unicycles, also whether the wheels can hold the funnels and what 2d does to the radii.

Exit 0: the scenario is valid (and, with --rate, feasible or marginal); 1: with --rate, the
report says INFEASIBLE or UNSTABLE, or the funnels need more speed than the wheels allow;
2: bad input (one line naming the field)."""
import math

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.analysis.check import check_lines, robot_lines
from ppc_formation_ros.core.errors import ScenarioError
from ppc_formation_ros.core.feasibility import COMPUTE_S, MODES, analyze, robot_feasibility
from ppc_formation_ros.core.laws import LAWS
from ppc_formation_ros.core.robots import MODELS
from ppc_formation_ros.core.scenario import load_scenario


def _ms(value, flag):
    """A delay flag in ms -> s; None stays None."""
    if value is None:
        return None
    if not (math.isfinite(value) and value >= 0):
        raise ScenarioError(flag, f"must be a finite number of ms >= 0, got {value:g}")
    return value / 1e3


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=cli.argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", help="scenario YAML")
    p.add_argument("--rate", type=float, help="also analyze sampled-data feasibility at this control rate (Hz)")
    p.add_argument("--controller", choices=LAWS, help="law for the feasibility analysis (default: the scenario's)")
    p.add_argument("--disturbance-scale", type=float, help="multiply the scenario's disturbance")
    p.add_argument("--disturbance-bound", type=cli.non_negative,
                   help="declared bound on every agent's ||delta_i|| in m/s (real robots), instead of the model")
    p.add_argument("--delay-ms", type=float, help="one-way delay of every measurement and command (default: the "
                                                  "scenario's channel.delay_ms)")
    p.add_argument("--jitter-ms", type=float, help="its uniform jitter, ± (default: the scenario's channel.jitter_ms)")
    p.add_argument("--loss-pct", type=float, default=0.0, help="packet loss in %% (an extra hold of the last command "
                                                               "in real time; lockstep waits)")
    p.add_argument("--mode", choices=MODES, default="lockstep",
                   help="lockstep (also the offline method): delays in whole periods; realtime: floor(L/dt)")
    p.add_argument("--compute-ms", type=float, default=COMPUTE_S * 1e3,
                   help="realtime: processing latency allowance of one loop (default %(default)g ms)")
    p.add_argument("--measured-delay-ms", type=float, metavar="L",
                   help="realtime: a measured measurement -> command latency (a run's latency_p99_ms, or its warm-up's "
                        "p99) in place of the channel's delays and the processing allowance")
    p.add_argument("--delay-bound-ms", type=float,
                   help="the aware law's declared delay bound (default: the scenario's performance.delay_bound_ms)")
    p.add_argument("--robot", choices=MODELS, help="robot model (default: the scenario's robot.model)")
    p.add_argument("--projection-distance", type=float, metavar="D", help="a unicycle's projection distance d in m")
    args = p.parse_args(argv)
    delay_s, jitter_s = _ms(args.delay_ms, "--delay-ms"), _ms(args.jitter_ms, "--jitter-ms")
    compute_s, bound_s = _ms(args.compute_ms, "--compute-ms"), _ms(args.delay_bound_ms, "--delay-bound-ms")
    measured_s = _ms(args.measured_delay_ms, "--measured-delay-ms")
    if measured_s is not None and args.mode != "realtime":
        raise ScenarioError("--measured-delay-ms", "a measured loop delay is a real-time one: it needs --mode realtime")
    if not (math.isfinite(args.loss_pct) and 0 <= args.loss_pct < 100):
        raise ScenarioError("--loss-pct", f"must be a percentage in [0, 100), got {args.loss_pct:g}")
    if args.rate is None and (delay_s is not None or jitter_s is not None or args.loss_pct > 0 or args.mode != "lockstep"):
        raise ScenarioError("--delay-ms", "the delay, loss and mode options need --rate HZ")
    if args.rate is None and args.disturbance_bound is not None:
        raise ScenarioError("--disturbance-bound", "the sampled-data feasibility it bounds needs --rate HZ")
    sc = load_scenario(args.config).with_overrides(  # raises ScenarioError (exit 2) for any infeasibility
        law=args.controller, disturbance_scale=args.disturbance_scale, rate_hz=args.rate, delay_bound_s=bound_s,
        robot_model=args.robot, projection_distance=args.projection_distance)
    print("\n".join(check_lines(sc)))
    robots = robot_feasibility(sc)
    if robots is not None:
        print("\n".join(robot_lines(robots)))
    if args.rate is not None:
        report = analyze(sc, args.rate, declared_bound=args.disturbance_bound, delay_s=delay_s, jitter_s=jitter_s,
                         loss_pct=args.loss_pct, mode=args.mode, compute_s=compute_s, measured_delay_s=measured_s)
        print("\n".join(report.lines()))
        if not report.ok:
            return cli.EXIT_FAILED
    return cli.EXIT_OK if robots is None or robots.feasible else cli.EXIT_FAILED


if __name__ == "__main__":
    cli.run_main(main)
