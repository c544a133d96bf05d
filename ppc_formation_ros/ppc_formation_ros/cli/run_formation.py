"""The launcher's command line: scripts/run_formation.py and the `run_formation` entry point
(`ros2 run ppc_formation_ros run_formation CONFIG ...`).

Runs the decentralized ROS 2 system: a world simulator, a leader and one process per agent.
Writes DIR/summary.json and DIR/trajectory.npz (the offline `sampled` layout) from the world's
ground truth, DIR/bag/ (every topic, a rosbag2 MCAP bag; --no-record skips it), DIR/plots/,
DIR/params.yaml, DIR/feasibility.txt (the whole feasibility report: the one printed shows at
most 12 edges, every edge that is not feasible among them), DIR/fastdds_profiles.xml (the
transport), DIR/logs/ and DIR/state/ (each agent's Algorithm 1 funnel, for restarts).
--foxglove [PORT] streams every topic live to the Foxglove app.
Exit codes: 0 success; 1 a process failed (its summary and trajectory are still written for the
steps done); 2 bad input, a real-time rate the warm-up finds not sustainable among it; 3 the
control loop was lost (an overrun, or the formation left the law's domain: the robots were stopped,
and the summary and trajectory are written); 130 interrupted.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import common as cli
from ..launcher import discovery
from ..launcher.options import EXIT_POLICIES, INTERFACES, RunOptions
from ..plants import make_plant
from ..launcher.selection import Selection
from ..launcher.viewers import FOXGLOVE_DEFAULT_PORT


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 < port < 65536:
        raise argparse.ArgumentTypeError(f"port must be in 1..65535, got {port}")
    return port


def main(argv=None) -> int:
    from rclpy.utilities import remove_ros_args

    from ..launcher.hosts import HostsUnavailable
    from ..launcher.run import run_formation

    p = cli.ArgumentParser(prog="run_formation", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_scenario_args(p, methods=False)
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--frame-seed", type=int, help="rotate every agent's frame uniformly at random (seeded)")
    p.add_argument("--out", default="runs/formation", help="output directory (default: %(default)s)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--timeout", type=cli.positive, help="give up after this many wall seconds")
    p.add_argument("--no-record", action="store_true", help="do not record the run to DIR/bag (rosbag2 MCAP)")
    p.add_argument("--foxglove", nargs="?", type=_port, const=FOXGLOVE_DEFAULT_PORT, metavar="PORT",
                   help=f"stream every topic to Foxglove over its WebSocket protocol on 127.0.0.1:PORT "
                        f"(default port {FOXGLOVE_DEFAULT_PORT})")
    p.add_argument("--discovery", choices=discovery.MODES, default="auto",
                   help="LOCALHOST discovery, or a Discovery Server of the run's own; auto: the server past "
                        f"{discovery.LOCALHOST_MAX_PROCESSES} processes (default: %(default)s)")
    p.add_argument("--agents-per-process", type=int, default=1, metavar="K",
                   help="run K agent nodes in each process, for machines with fewer cores than robots (default: 1)")
    p.add_argument("--single-process", action="store_true",
                   help="run every node (world, agents, leader, recorder, markers) in one process and executor, "
                        "as ROS 2 components in one container: the fastest simulation on few cores, but no robot "
                        "runs or fails apart (docs/conventions.md \"Process layout\")")
    p.add_argument("--rt-priority", type=int, metavar="P",
                   help="SCHED_FIFO priority 1..99 of the control loop's processes (the world, the agents, the "
                        "leader) and the recorder, or 0 for normal scheduling (default: 50 in real time where this machine allows "
                        "it, else normal; normal in lockstep; docs/conventions.md \"Scheduling\")")
    p.add_argument("--force", action="store_true",
                   help="real time: run even if the warm-up before the first step finds the rate not sustainable "
                        "on this machine (docs/reliability.md \"Overloaded loops\")")
    p.add_argument("--no-delay-adaptation", action="store_true",
                   help="real time: the agents keep the scenario's declared delay bound instead of the gain cap of "
                        "their own measured loop delay (for comparison; docs/reliability.md \"Overloaded loops\")")
    lab = p.add_argument_group("the lab's interface (docs/robots.md)")
    lab.add_argument("--interface", choices=INTERFACES, default="ours",
                     help="ours: the world measures for the agents; lab: the world is robots and a motion capture "
                          "(/<robot>/pose, /<robot>/cmd_vel), a pose bridge beside each agent (default: %(default)s)")
    lab.add_argument("--unstamped-cmd-vel", action="store_true",
                     help="lab, lockstep: /<robot>/cmd_vel is geometry_msgs/Twist, not TwistStamped")
    lab.add_argument("--lose-tracking", action="append", default=[], metavar="ROBOT@T",
                     help="lab: the motion capture loses ROBOT from sim time T s on (a fault; repeatable)")
    p.add_argument("--on-agent-exit", choices=EXIT_POLICIES, default="fail",
                   help="when an agent process exits: fail the run, let its robot stop, or restart it "
                        "(default: %(default)s; docs/reliability.md)")
    p.add_argument("--max-restarts", type=int, default=3, help="restarts per agent process (default: %(default)s)")
    net = p.add_argument_group("across machines (docs/multi_host.md)")
    net.add_argument("--nodes", metavar="PARTS",
                     help="start only these parts here, e.g. world,leader,recorder or agents:1-3 (default: all); "
                          "the others run on other machines with the same command and --domain-id")
    net.add_argument("--domain-id", type=int, metavar="ID", help="ROS_DOMAIN_ID of a run that spans machines "
                     "(default: a free one of this machine's, held for the run)")
    net.add_argument("--discovery-server", metavar="HOST:PORT",
                     help="find the other parts through this Fast DDS Discovery Server instead of --discovery")
    net.add_argument("--hosts", type=int, default=0, metavar="K",
                     help="run over K emulated hosts (network namespaces; needs root and `ip`): host 0 holds the "
                          "world, the leader and the recorder, the agents are spread over hosts 1..K-1")
    net.add_argument("--loss-pct", type=float, default=0.0, metavar="P",
                     help="with --hosts: drop P %% of the UDP packets leaving each host (nftables; needs `nft`)")
    args = p.parse_args(remove_ros_args(sys.argv[1:] if argv is None else argv))
    sc = cli.scenario_from_args(args, method="sampled")
    make_plant(sc)  # a plant that cannot be built (no mujoco) is one line and exit 2, before anything starts
    try:
        opts = options_from_args(args, sc.n)
    except ValueError as err:
        return cli.bad_input(err)
    if args.foxglove is not None:
        print(f"Foxglove: open ws://127.0.0.1:{args.foxglove} in the Foxglove app (layout: config/foxglove_layout.json)",
              flush=True)
    try:
        res = run_formation(sc, args.mode, Path(args.out), opts=opts)
    except (ValueError, HostsUnavailable) as err:
        return cli.bad_input(err)
    nodes = opts.nodes
    if res.summary and not args.hosts:  # with --hosts, host 0's launcher printed these lines
        print(result_line(res.summary, args.mode))
        print(f"wrote {args.out}/summary.json, {args.out}/trajectory.npz" + ("" if args.no_plots else f", {args.out}/plots/"))
    elif nodes is not None and not nodes.world and res.exit_code == 0:
        print(f"this machine's part of the run ({nodes.text()}) is done; the world's machine writes the summary")
    return res.exit_code


def options_from_args(args, n_agents: int) -> RunOptions:
    """The launch options of a parsed command line, checked (ValueError: exit 2)."""
    return RunOptions(mode=args.mode, plots=not args.no_plots, timeout_s=args.timeout, record=not args.no_record,
                      foxglove_port=args.foxglove, discovery_mode=args.discovery,
                      agents_per_process=args.agents_per_process, on_agent_exit=args.on_agent_exit,
                      max_restarts=args.max_restarts, nodes=Selection.parse(args.nodes, n_agents) if args.nodes else None,
                      domain_id=args.domain_id, discovery_server=args.discovery_server, hosts=args.hosts,
                      loss_pct=args.loss_pct, single_process=args.single_process, rt_priority=args.rt_priority,
                      force=args.force, adapt_delay=not args.no_delay_adaptation, interface=args.interface,
                      stamped_cmd_vel=not args.unstamped_cmd_vel, lost_tracking=tuple(args.lose_tracking))


def result_line(s: dict, mode: str) -> str:
    """The run's one-line result, from its summary.json. A real-time run stopped before any
    command answered a measurement has no latency (None in the summary)."""
    lat = ""
    if s.get("latency_p50_ms") is not None:
        lat = f", latency p50 {s['latency_p50_ms']:.3f} ms / p99 {s['latency_p99_ms']:.3f} ms"
    elif "latency_p50_ms" in s:
        lat = ", no latency (no command answered a measurement)"
    return (f"{s['scenario']}: {s['controller']} over ROS ({mode}, {s['rate_hz']:g} Hz), {s['steps']} steps "
            f"in {s['wall_time_s']:.2f} s (real-time factor {s['real_time_factor']:.2f}): final shape error "
            f"{s['final_shape_error']:.3g}, min funnel margin {s['min_funnel_margin']:.3g}{lat}")


def entry_point() -> None:
    cli.run_main(main)


if __name__ == "__main__":
    entry_point()
