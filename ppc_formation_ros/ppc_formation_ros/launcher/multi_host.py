"""`--hosts K`: one run over K emulated hosts (hosts.py), each a partial launch (`--nodes`) of
the same command line, as on K real machines (docs/multi_host.md).

Host 0 runs the world, the leader, the recorder and the viewers, and writes DIR/ as a
one-host run does; host h >= 1 runs a block of agents and writes DIR/hosts/h<h>/. The
launchers meet on one ROS_DOMAIN_ID with SUBNET discovery over UDP (FASTDDS_BUILTIN_TRANSPORTS
=UDPv4: never shared memory between hosts), with the reliability timing of discovery.py.
When every host is done, this launcher writes the run's summary from host 0's ground truth
with every host's drop counts and restarts, and each host's packet counts (and, with loss,
the packets the loss rule dropped).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..core.feasibility import analyze
from .environment import isolated_env, unique_domain
from .hosts import Hosts, HostsUnavailable, missing_requirements
from ..runtime import scheduling
from .options import RunOptions
from .processes import Proc, start_command, stop_all, tail
from .results import REPORT_EDGES, RunResult, report_summary, write_live_run
from .selection import split_over_hosts

POLL_S = 0.05
# after host 0 is done, for the other hosts' agents to finish: longer than an agent's own
# wait for its readers to leave (nodes/agent.END_ACK_TIMEOUT_S, 30 s), which may have begun
# only at the last step, so that the agent gives up first and exits 0, never killed here
HOST_EXIT_GRACE_S = 45.0


def host_arguments(sc, opts: RunOptions, out: Path, selection: str, domain: int, rt_priority: int = 0) -> list:
    """The run_formation command line of one host: the scenario file with every override the
    Scenario carries, so that each host builds the same run."""
    args = [str(Path(sc.source).resolve()), "--mode", opts.mode, "--controller", sc.law,
            "--disturbance-scale", repr(sc.disturbance_scale), "--rate", repr(sc.rate_hz),
            "--duration", repr(sc.duration), "--out", str(out), "--no-plots", "--nodes", selection,
            "--domain-id", str(domain), "--discovery", "subnet", "--agents-per-process", str(opts.agents_per_process),
            "--on-agent-exit", opts.on_agent_exit, "--max-restarts", str(opts.max_restarts),
            "--rt-priority", str(rt_priority)]
    if sc.frame_seed is not None:
        args += ["--frame-seed", str(sc.frame_seed)]
    args += ["--robot", sc.robot.model, "--plant", sc.plant]
    if sc.robot.unicycle:
        args += ["--projection-distance", repr(sc.robot.projection_distance)]
    args += interface_arguments(opts)
    ch = sc.channel
    args += ["--delay-ms", repr(ch.delay_s * 1e3), "--jitter-ms", repr(ch.jitter_s * 1e3), "--channel-seed", str(ch.seed),
             "--delay-bound-ms", repr(sc.delay_bound_s * 1e3)]
    if not opts.record:
        args.append("--no-record")
    if opts.force:
        args.append("--force")
    if not opts.adapt_delay:
        args.append("--no-delay-adaptation")
    if opts.timeout_s is not None:
        args += ["--timeout", repr(opts.timeout_s)]
    return args


def interface_arguments(opts: RunOptions) -> list:
    """The command line's lab interface flags of `opts` (none for our interface)."""
    if opts.interface == "ours":
        return []
    return (["--interface", opts.interface] + (["--unstamped-cmd-vel"] if not opts.stamped_cmd_vel else [])
            + [f"--lose-tracking={item}" for item in opts.lost_tracking])


def run_on_hosts(sc, opts: RunOptions, out: Path, report) -> RunResult:
    """The run over opts.hosts emulated hosts; its result, with the summary of host 0's world."""
    mode, hosts, loss_pct = opts.mode, opts.hosts, opts.loss_pct
    selections, priority = _check_hosts(sc, opts)
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    (out / "world.npz").unlink(missing_ok=True)
    result = RunResult(exit_code=0)

    def say(msg):
        result.messages.append(msg)
        report(msg)

    if loss_pct > 0:  # each host's launcher reports the lossless analysis; this one counts the loss
        for line in analyze(sc, mode=mode, loss_pct=loss_pct).lines(max_edges=REPORT_EDGES):
            say(f"with {loss_pct:g} % loss: {line}")
    dirs = [out] + [out / "hosts" / f"h{h}" for h in range(1, hosts)]
    procs: list[Proc] = []
    interrupted = False
    traffic = []
    started = time.monotonic()
    with unique_domain() as domain, Hosts(hosts, loss_pct, report=say) as net:
        env = dict(isolated_env(domain), FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
        try:
            _start_hosts(sc, opts, net, env, dirs, selections, domain, priority, logs, procs)
            say(f"hosts: {hosts} network namespaces ({net.run_id}), 198.18.0.1-{hosts} on one bridge, DDS over UDP "
                f"with SUBNET discovery on ROS_DOMAIN_ID {domain}; loss {loss_pct:g} % of the UDP packets leaving "
                f"each host; host 0: {selections[0].text()}; "
                + "; ".join(f"host {h}: {selections[h].text()}" for h in range(1, hosts)))
            result.exit_code = _wait_for_hosts(procs, say)
            traffic = net.traffic()
        except KeyboardInterrupt:
            interrupted = True
            say("interrupted: stopping every host")
        finally:
            stop_all(procs, say)
        for p in procs[:-1]:
            if p.returncode not in (0, None) and not result.exit_code and not interrupted:
                say(f"{p.name} failed with exit code {p.returncode}:\n{tail(p.log)}")
                result.exit_code = 1
    if interrupted:
        result.exit_code = 130
    _write_results(sc, opts, out, dirs, traffic, priority, time.monotonic() - started, result, say)
    return result


def _check_hosts(sc, opts: RunOptions):
    """(each host's selection, the control loop's priority), or HostsUnavailable / ValueError."""
    problem = missing_requirements(opts.loss_pct)
    if problem:
        raise HostsUnavailable(problem)
    if not Path(sc.source).is_file():
        raise ValueError("--hosts needs a scenario file: every host loads it")
    if opts.hosts - 1 > sc.n:
        raise ValueError(f"--hosts {opts.hosts}: more agent hosts ({opts.hosts - 1}) than agents ({sc.n})")
    selections = split_over_hosts(sc.n, opts.hosts)
    priority, _ = scheduling.control_priority(opts.rt_priority, opts.mode)  # every host is this machine: decided once
    if opts.agents_per_process > 1 and any(len(s.agents) % opts.agents_per_process for s in selections[1:-1]):
        raise ValueError("--agents-per-process must divide each host's block of agents")
    return selections, priority


def _start_hosts(sc, opts: RunOptions, net, env, dirs, selections, domain, priority, logs, procs) -> None:
    """One partial launch per host, the agents' hosts first (the world waits for them), into procs."""
    for h in reversed(range(opts.hosts)):
        args = host_arguments(sc, opts, dirs[h], selections[h].text(), domain, rt_priority=priority)
        dirs[h].mkdir(parents=True, exist_ok=True)
        cmd = [*net.exec_prefix(h), sys.executable, "-m", "ppc_formation_ros.cli.run_formation", *args]
        procs.append(start_command(f"host_{h}", cmd, env, logs / f"host_{h}.log", sys.stdout if h == 0 else None))


def _wait_for_hosts(procs, say) -> int:
    """Until host 0 (the last started) ends, failing on another host's error; then the others'
    end, up to HOST_EXIT_GRACE_S. The exit code so far."""
    world_host = procs[-1]
    while world_host.returncode is None:
        bad = [p for p in procs[:-1] if p.returncode not in (None, 0)]
        if bad:
            say(f"{bad[0].name} failed with exit code {bad[0].returncode}:\n{tail(bad[0].log)}")
            return 1
        time.sleep(POLL_S)
    code = 0
    if world_host.returncode not in (None, 0):
        say(f"host 0 (the world's) failed with exit code {world_host.returncode}:\n{tail(world_host.log)}")
        code = world_host.returncode if world_host.returncode in (2, 3) else 1
    deadline = time.monotonic() + HOST_EXIT_GRACE_S
    while any(p.returncode is None for p in procs) and time.monotonic() < deadline and not code:
        time.sleep(POLL_S)
    return code


def _write_results(sc, opts: RunOptions, out: Path, dirs, traffic, priority, wall_s: float, result, say) -> None:
    """The run's summary from host 0's ground truth, every host's drops and restarts, and the traffic."""
    restarts = np.zeros(sc.n, dtype=int)
    for d in dirs:
        try:
            restarts += np.asarray(json.loads((d / "logs" / "launcher.json").read_text())["agent_restarts"])
        except (OSError, ValueError, KeyError):
            pass
    if not (out / "world.npz").exists():
        if result.exit_code == 0:
            say("host 0 finished without the world's output")
            result.exit_code = 1
        return
    extra = dict(hosts=opts.hosts, loss_pct=opts.loss_pct, network=traffic, rt_priority=priority,
                 udp_packets_dropped=int(sum(t.get("udp_dropped", 0) for t in traffic)), launch_wall_time_s=wall_s)
    result.summary = s = write_live_run(sc, out / "world.npz", out, opts.plots, restarts,
                                        more_logs=[d / "logs" for d in dirs[1:]], extra_summary=extra)
    report_summary(s, sc, say)
    if opts.loss_pct > 0:
        sent = sum(t.get("udp_packets", 0) for t in traffic)
        say(f"loss: the hosts' rules dropped {s['udp_packets_dropped']} of {sent} UDP packets "
            f"({100.0 * s['udp_packets_dropped'] / max(sent, 1):.2f} %)")
