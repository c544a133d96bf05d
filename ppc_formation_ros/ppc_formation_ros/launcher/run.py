"""run_formation(): the multi-process system behind scripts/run_formation.py.

It starts the world, the leader (if the scenario has one), the agents (one process per robot,
or `agents_per_process` agent nodes per process), a recorder if asked, and any extra processes,
or, with `single_process`, all of these nodes but the extra processes in one process
(nodes/container.py),
each as `sys.executable` in its own session, on a unique ROS_DOMAIN_ID, with LOCALHOST
discovery or, past what that holds, a Discovery Server of the run's own (discovery.py).

While the world runs it supervises the others (docs/reliability.md). An agent process that
exits is handled by `on_agent_exit`:
- `fail` stops the run (exit 1), still writing the summary and trajectory of the steps done;
- `stop` lets its robots stand still (the world zeroes their velocity) and the run goes on;
- `restart` starts it again, up to `max_restarts` times per process. It continues with its
  own Algorithm 1 funnel of t = 0, which it kept in DIR/state/agent_<i>.json; in lockstep the
  world waits for it, so the trajectory is that of an uninterrupted run.
The world, the leader, the recorder or an extra process exiting with an error fails the run,
reported within one polling period (50 ms).

At the end it stops everything (SIGINT, then SIGTERM, then SIGKILL after grace periods,
reporting any process it had to kill) and writes the run directory from the world's ground
truth with the same code as the offline simulator.
"""
from __future__ import annotations

import contextlib
import json
import re
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ppc_formation_msgs_py import topics

from ..bag.info import lost_line
from ..core.feasibility import analyze
from ..core.scenario import Scenario
from ..core.simulate import make_trajectory
from ..run_io import write_run
from .. import scheduling
from . import discovery
from .environment import isolated_env, unique_domain
from .forkserver import ForkServerError
from .parameters import start_timeout, write_parameters
from .processes import TEARDOWN_CUT_SHORT, fork_server, restart, start_process, stop_all, tail, wait_for_exit
from .selection import Selection
from .viewers import start_viewers

EXIT_POLICIES = ("fail", "stop", "restart")
POLL_S = 0.05
AGENTS_END_S = 35.0  # after a complete run: how long the agents may take to end by themselves
STUCK_SHOWN = 3  # a world that timed out waiting for agents: the log tails of at most this many
#: the feasibility report printed before a run shows at most this many edges (every edge that is
#: not feasible always): at n = 100 the whole table was 294 rows. DIR/feasibility.txt has them all
REPORT_EDGES = 12


@dataclass
class RunResult:
    exit_code: int
    summary: dict | None = None
    messages: list[str] = field(default_factory=list)


def agent_groups(n: int, per_process: int) -> list[list[int]]:
    """Agent ids 1..n in consecutive groups of `per_process`."""
    return [list(range(a, min(a + per_process, n + 1))) for a in range(1, n + 1, per_process)]


def feasibility_report(sc: Scenario, mode: str, out: Path) -> list[str]:
    """The lines printed before a run: the feasibility report, its table cut to REPORT_EDGES
    rows (never an edge that is not feasible). The whole report goes to DIR/feasibility.txt."""
    report = analyze(sc, mode=mode)
    whole, lines = report.lines(), report.lines(max_edges=REPORT_EDGES)
    path = out / "feasibility.txt"
    path.write_text("\n".join(whole) + "\n")
    if len(lines) < len(whole):
        lines[-1] += f": every edge in {path}"
    return lines


def run_formation(sc: Scenario, mode: str, out: Path, plots: bool = True, extra_processes=(),
                  timeout_s: float | None = None, report=print, record: bool = False, discovery_mode: str = "auto",
                  agents_per_process: int = 1, on_agent_exit: str = "fail", max_restarts: int = 3,
                  side_processes=(), foxglove_port: int | None = None, stale_periods: float = 3.0,
                  nodes: Selection | None = None, domain_id: int | None = None,
                  discovery_server: str | None = None, hosts: int = 0, loss_pct: float = 0.0,
                  single_process: bool = False, rt_priority: int | None = None) -> RunResult:
    """Run the multi-process system. `extra_processes` are callables (env, logs) -> Proc started
    with the nodes: recorders or probes that subscribe to every world topic (/clock,
    /world/poses and every /agent_<i>/neighbors); the world holds back the first step until
    they are matched. `side_processes` are started the same way, but the world does not wait
    for them (e.g. a fault injector). With `record`, a recorder node writes every topic to
    DIR/bag/. With `record` or `foxglove_port`, the markers node draws the formation on
    /formation/markers (recorded: in the recorder's process); `foxglove_port` streams every
    topic over the Foxglove WebSocket protocol (viewers.py). In real time, a command or
    measurement older than `stale_periods` control periods is stale (docs/reliability.md).

    Across machines (docs/multi_host.md): `nodes` starts only that part of the system here, on
    `domain_id` (the same on every machine), finding the other parts by `discovery_mode`
    'subnet' or through `discovery_server` (HOST:PORT); without the world, it runs until its
    agents have answered the last step. `hosts` = K runs the system over K emulated hosts
    (network namespaces, hosts.py), each a partial launch, with `loss_pct` % of the UDP packets
    leaving each host dropped.

    `single_process` runs the world, the agents, the leader, the recorder and the markers as
    nodes of one process and one executor (nodes/container.py): the same nodes and topics, with
    no process boundary in a step. It takes no partial launch, no hosts, no grouping and no
    exit policy but 'fail', since no robot's process can fail apart from the others.

    `rt_priority` is the SCHED_FIFO priority of the control loop's processes (the world, the
    agents, the leader; the container in one process) and of the recorder, 0 for normal
    scheduling; None: 50 in real time where this machine allows it, normal in lockstep
    (scheduling.py)."""
    if mode == "lockstep":
        sc.channel.whole_steps(sc.rate_hz)  # lockstep delays by whole steps: ScenarioError (exit 2) if not
    if single_process and (hosts or nodes is not None or agents_per_process != 1 or on_agent_exit != "fail"):
        raise ValueError("--single-process runs every node in one process: it takes no --hosts, --nodes, "
                         "--agents-per-process or --on-agent-exit other than fail")
    if hosts:
        from .multi_host import run_on_hosts

        if extra_processes or side_processes or foxglove_port is not None or nodes is not None:
            raise ValueError("--hosts runs the whole system itself: it takes no --nodes, --foxglove or probes")
        if domain_id is not None or discovery_server is not None or discovery_mode != "auto":
            raise ValueError("--hosts chooses its own domain and discovery (SUBNET over its emulated network): "
                             "it takes no --domain-id, --discovery-server or --discovery")
        return run_on_hosts(sc, mode, out, hosts, loss_pct, plots=plots, timeout_s=timeout_s, report=report,
                            record=record, agents_per_process=agents_per_process, on_agent_exit=on_agent_exit,
                            max_restarts=max_restarts, rt_priority=rt_priority)
    if loss_pct:
        raise ValueError("--loss-pct needs --hosts (loss is real: it is applied on the emulated hosts' links)")
    sel = nodes if nodes is not None else Selection.everything(sc.n)
    if not sel.is_everything(sc.n) and domain_id is None:
        raise ValueError("a partial launch (--nodes) needs --domain-id, the same on every machine of the run")
    markers = record or foxglove_port is not None
    # a recorded run's markers node rides in the recorder's process (nodes/recorder.py main)
    markers_process = markers and not record and not single_process
    if on_agent_exit not in EXIT_POLICIES:
        raise ValueError(f"on_agent_exit: must be one of {list(EXIT_POLICIES)}, got {on_agent_exit!r}")
    if agents_per_process < 1 or max_restarts < 0:
        raise ValueError("agents_per_process must be >= 1 and max_restarts >= 0")
    priority, scheduling_note = scheduling.control_priority(rt_priority, mode)  # ValueError (exit 2) if refused
    result = RunResult(exit_code=0)

    def say(msg):
        result.messages.append(msg)
        report(msg)

    groups = agent_groups(sc.n, agents_per_process)

    def processes(part: Selection, agent_processes: list) -> int:
        """The ROS processes that `part` of the run starts (probes go with every part)."""
        if single_process:
            return 1 + len(extra_processes) + len(side_processes) + int(foxglove_port is not None)
        return (len(agent_processes) + int(part.world) + int(sc.leader is not None and part.leader)
                + int(record and part.recorder) + len(extra_processes) + len(side_processes)
                + (int(markers_process) + int(foxglove_port is not None) if part.viewers else 0))

    n_procs = processes(Selection.everything(sc.n), groups)  # of the whole run, on every machine
    how = "external server" if discovery_server else discovery.choose(discovery_mode, n_procs)
    local_groups = [] if single_process else [g for g in groups if set(g) <= sel.agents]
    if not single_process and sum(map(len, local_groups)) != len(sel.agents):
        raise ValueError(f"--nodes: agents {sorted(sel.agents)} split a group of --agents-per-process "
                         f"{agents_per_process}; select whole groups")
    here = processes(sel, local_groups)
    if here > (cap := discovery.max_processes(how)):
        need = -(-len(sel.agents) // (cap - (here - len(local_groups))))
        raise ValueError(f"{here} ROS processes on this machine: one ROS domain holds at most {cap} here "
                         f"(Fast DDS's ports, discovery {how}); group the agents with --agents-per-process "
                         f"{max(need, 2)} or more")
    # DIR is touched only once the command line is known to be good: a refused one leaves a
    # previous run's files as they were
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    for stale in (out / "state", logs / "stats"):  # a previous run's funnels and counts are not ours
        shutil.rmtree(stale, ignore_errors=True)
    world_out = out / "world.npz"
    world_out.unlink(missing_ok=True)
    restarts = np.zeros(sc.n, dtype=int)
    interrupted = False
    with contextlib.ExitStack() as stack:
        domain = domain_id if domain_id is not None else stack.enter_context(unique_domain())
        env = isolated_env(domain)
        # started first, so that its imports overlap the feasibility report's work
        forks = None if single_process else stack.enter_context(fork_server(env, logs, str(out)))
        for line in [*feasibility_report(sc, mode, out), *([scheduling_note] if scheduling_note else [])]:
            say(line)
        if how in ("subnet", "external server"):
            env = discovery.network_env(env, out / "fastdds_profiles.xml", server=discovery_server)
        elif how in ("localhost", "server"):
            env = discovery.loopback_env(env, out / "fastdds_profiles.xml", agents=sc.n, server=how == "server")
        server = None
        bag_dir = out / "bag"
        if record and bag_dir.exists():
            shutil.rmtree(bag_dir)
        params = write_parameters(sc, mode, out, world_out, len(extra_processes), bag_dir if record else None,
                                  on_agent_exit, markers, foxglove_port, stale_periods, n_procs)
        common = ["--params-file", str(params)]
        procs = []
        recorder = None
        t0 = time.monotonic()
        try:
            if how == "server":
                server = discovery.DiscoveryServer(logs / "discovery_server.log")
                say(f"discovery: a Fast DDS Discovery Server on {server.address} for {n_procs} processes "
                    f"(LOCALHOST holds {discovery.LOCALHOST_MAX_PROCESSES}); its log is {server.log}")
            agent_env = server.client_env(env) if server else env
            tool_env = server.client_env(env, super_client=True) if server else discovery.super_client(env)
            # the control loop's processes, and the recorder: at normal priority under a control loop
            # at SCHED_FIFO, it fell more than the writers' history behind (lost 1 877 of 3 000 steps
            # of every topic, lockstep), and just below the loop's priority still did
            control = {scheduling.ENV: str(priority)} if priority else {}
            agent_env = dict(agent_env, **control)
            loop_env = dict(tool_env, **control)  # the world (or the container) and the recorder
            for group in local_groups:
                if len(group) == 1:
                    procs.append(start_process(f"agent_{group[0]}", "ppc_formation_ros.nodes.agent",
                                               ["-r", f"__ns:={topics.agent_namespace(group[0])}", *common],
                                               agent_env, logs, agents=group))
                else:
                    procs.append(start_process(f"agents_{group[0]}-{group[-1]}", "ppc_formation_ros.nodes.agent",
                                               common, agent_env, logs, agents=group,
                                               extra_args=["--agents", ",".join(map(str, group))]))
            if sc.leader is not None and sel.leader and not single_process:
                procs.append(start_process("leader", "ppc_formation_ros.nodes.leader", common, agent_env, logs))
            for factory in (*extra_processes, *side_processes):
                procs.append(factory(tool_env, logs))
            viewers = (start_viewers(start_process, common, tool_env, logs, markers_process, foxglove_port)
                       if sel.viewers else [])
            procs += viewers
            world = None  # the process whose end is the run's (the container's, in one)
            if single_process:
                world = start_process("container", "ppc_formation_ros.nodes.container", common, loop_env, logs,
                                      stdout=sys.stdout, extra_args=container_args(sc, record, markers))
                procs.append(world)
            else:
                if record and sel.recorder:
                    recorder = start_process("recorder", "ppc_formation_ros.nodes.recorder", common, loop_env, logs,
                                             extra_args=["--markers"] if markers else [])
                    procs.append(recorder)
                if sel.world:
                    world = start_process("world", "ppc_formation_ros.nodes.world", common, loop_env, logs,
                                          stdout=sys.stdout)
                    procs.append(world)
            here = "" if sel.is_everything(sc.n) else f" (--nodes {sel.text()} of the run)"
            layout = ("all nodes in one" if single_process
                      else f"{len(local_groups)} for {len(sel.agents)} of {sc.n} agents")
            say(f"started {len(procs)} processes ({layout}){here} "
                f"on ROS_DOMAIN_ID {domain} ({mode}, {sc.rate_hz:g} Hz, {sc.duration:g} s, discovery {how}); "
                f"logs in {logs}")
            limit = timeout_s if timeout_s is not None else (start_timeout(n_procs) + 60.0
                                                             + 20.0 * sc.duration * max(1.0, sc.rate_hz / 1000.0))
            gone = set()

            def running() -> bool:
                if world is not None:
                    return world.returncode is None
                # without the world: until our agents (and a recorder) end by themselves; the
                # leader and the viewers never do, and are stopped then. A machine of neither
                # runs until it is stopped (docs/multi_host.md)
                ending = [p for p in procs if p.agents or p is recorder] or procs
                return any(p.returncode is None and id(p) not in gone for p in ending)

            while running():
                if forks is not None and forks.failure():
                    break  # reported below
                failed = False
                for idx, p in enumerate(procs):
                    if p is world or p.returncode is None or id(p) in gone:
                        continue
                    if p.agents and p.exited_well:  # it answered the last step: done
                        gone.add(id(p))
                        continue
                    if not p.agents:
                        if not p.exited_well:
                            say(f"{p.name} exited early with code {p.returncode}:\n{tail(p.log)}")
                            failed = True
                        continue
                    code, ids = p.returncode, ", ".join(map(str, p.agents))
                    if on_agent_exit == "restart" and restarts[p.agents[0] - 1] < max_restarts:
                        procs[idx] = restart(p)
                        restarts[np.asarray(p.agents) - 1] += 1
                        say(f"{p.name} exited with code {code}: restarted it (restart {restarts[p.agents[0] - 1]} "
                            f"of at most {max_restarts}); agent {ids} continues with its funnel of t = 0")
                    elif on_agent_exit == "stop":
                        gone.add(id(p))
                        say(f"{p.name} exited with code {code}: agent {ids} stands still (--on-agent-exit stop), "
                            f"the others go on")
                    else:
                        why = (f"it was restarted {max_restarts} times already" if on_agent_exit == "restart"
                               else "--on-agent-exit fail")
                        say(f"{p.name} exited with code {code} ({why}): stopping the run\n{tail(p.log)}")
                        failed = True
                if failed:
                    result.exit_code = 1
                    break
                if time.monotonic() - t0 > limit:
                    say(f"the run did not finish within {limit:g} s")
                    result.exit_code = 1
                    break
                time.sleep(POLL_S)
            if forks is not None and (why := forks.failure()):
                say(why)
                result.exit_code = 1
            elif world is not None and world.returncode is not None and not world.exited_well:  # reported now
                say(f"{world.name} failed with exit code {world.returncode}:\n{tail(world.log)}{stuck_agents(world, procs)}")
                result.exit_code = 1
            if recorder is not None and (world is None or world.exited_well):
                wait_for_exit([recorder], 60.0, POLL_S)  # the recorder drains its queues and stops by itself
            if world is not None and world.exited_well:
                # the viewers (the Foxglove bridge, an unrecorded run's markers) draw until they
                # are stopped, and an agent ends only once the readers of its edges have left: so
                # they are stopped now, or every agent waits out its 30 s (nodes/agent.py). A
                # recorded run's markers left with the recorder, which holds their last messages.
                stop_all(viewers, say)
                # the agents end by themselves once the world has left (nodes/agent.py); at n = 100
                # one process each on 2 cores that took longer than stop_all's grace after SIGINT
                wait_for_exit([p for p in procs if p.agents], AGENTS_END_S, POLL_S)
        except KeyboardInterrupt:
            interrupted = True
            say("interrupted: stopping every process")
        except ForkServerError as err:  # a process could not be started: the machine's fault, not the run's
            say(f"could not start the run's processes: {err}")
            result.exit_code = 1
        finally:
            # the recorder last: the others' writers first wait for it to acknowledge what they
            # sent (nodes/spin.py), so that a stopped run's bag holds all of it
            stop_all([p for p in procs if p is not recorder], say)
            stop_all([p for p in procs if p is recorder], say)
            if server is not None:
                server.stop()
        if cut_short := [p.name for p in procs if p.returncode == TEARDOWN_CUT_SHORT]:
            say(f"rclpy's teardown hung in {', '.join(cut_short)} after the work was done: cut short "
                f"(nodes/spin.py; the stacks are in the logs)")
        for p in procs:
            code = p.returncode
            if p.exited_well:
                continue
            if p.agents and on_agent_exit != "fail" and code is not None:
                continue  # handled by the policy above
            if p.killed_with is None and code is not None and not (p.asked_to_stop and code in (-2, 130)):
                if result.exit_code == 0:
                    say(f"{p.name} failed with exit code {code}:\n{tail(p.log)}")
                result.exit_code = 1
            # a process that needed SIGTERM/SIGKILL after the run ended is reported by stop_all;
            # the run's data is complete, so that alone does not fail it
    if interrupted:
        result.exit_code = 130
    (logs / "launcher.json").write_text(json.dumps({"agent_restarts": restarts.tolist()}))  # for --hosts
    if not sel.world:
        return result  # the world's machine writes the summary
    if world_out.exists():
        result.summary = s = write_live_run(sc, world_out, out, plots, restarts, extra_summary=dict(rt_priority=priority))
        report_summary(s, sc, say)
        if (line := bag_lacks(s)) and result.exit_code == 0:
            say(line)
            result.exit_code = 1
    elif result.exit_code == 0:
        say("the world finished without writing its output")
        result.exit_code = 1
    return result


def container_args(sc: Scenario, record: bool, markers: bool) -> list[str]:
    """nodes/container.py's arguments for every node of the run."""
    return (["--agents", ",".join(map(str, range(1, sc.n + 1)))] + (["--leader"] if sc.leader is not None else [])
            + (["--recorder"] if record else []) + (["--markers"] if markers else []))


def report_summary(s: dict, sc: Scenario, say) -> None:
    """The lines a finished run adds about its faults."""
    if not s["complete"]:
        say(f"the run stopped at t = {s['duration_s']:g} s of {sc.duration:g} s: wrote the summary and "
            f"trajectory of the {s['steps']} steps done")
    if s["funnel_exit_events"]:
        say(f"funnel: {s['funnel_exit_events']} exit events; {s['funnel_violation_samples']} of {s['steps'] + 1} "
            f"samples had an edge outside its bounds (min margin {s['min_funnel_margin']:.3g}); the agents "
            f"reported each exit on /diagnostics and in their logs")
    if s["dropped_messages"]:
        say(f"dropped invalid messages: {s['dropped_messages']} (reported on /diagnostics and in the logs)")
    if any(s.get("unanswered_steps", ())):
        say(f"steps no command answered (a late agent answered a newer measurement), per agent: "
            f"{s['unanswered_steps']}")
    if any(s["stale_command_steps"]):
        say(f"steps with a stale or absent command (velocity zero), per agent: {s['stale_command_steps']}")


def bag_lacks(s: dict) -> str | None:
    """The line that fails a run whose bag lacks messages, from the recorder's own count
    (summary.json's `bag_lost_messages`), however the recorder ended: one stopped by a signal
    (its 60 s to finish past, or a Ctrl-C) writes its count but exits 0."""
    lost = s.get("bag_lost_messages") or {}
    return lost_line(lost) if lost else None


def collect_stats(*logs: Path, key: str = "dropped_messages") -> dict:
    """The nodes' counts under `key` (logs/stats/*.json, written at shutdown), added up per name:
    the drops per reason, or the recorder's lost messages per topic (`bag_lost_messages`)."""
    total: dict[str, int] = {}
    for path in sorted(p for d in logs for p in (d / "stats").glob("*.json")):
        try:
            stats = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        for name, count in stats.get(key, {}).items():
            total[name] = total.get(name, 0) + int(count)
    return total


def write_live_run(sc: Scenario, world_npz: Path, out: Path, plots: bool, restarts=None, more_logs=(),
                   extra_summary: dict | None = None) -> dict:
    """summary.json and trajectory.npz from the world's ground truth, as the offline simulator
    writes them (the same `make_trajectory` and `summarize`), plus the run's fault counts (from
    out/logs and `more_logs`, the other hosts' log folders)."""
    z = np.load(world_npz)
    t = z["t"]
    meta = dict(scenario=sc.name, controller=sc.law, method="sampled", rate_hz=sc.rate_hz,
                duration_s=float(t[-1]), n_agents=sc.n, dimension=sc.m, disturbance_scale=sc.disturbance_scale,
                steps=int(z["steps"]), wall_time_s=float(z["wall_time_s"]))
    traj = make_trajectory(sc, t, z["q"], meta)
    extra = {}
    if str(z["mode"]) == "realtime":
        per_step = z["latency_s"][:-1]  # (steps, agents); NaN: no command answered that step
        lat = per_step[np.isfinite(per_step)] * 1e3
        extra = dict(latency_p50_ms=float(np.percentile(lat, 50)) if lat.size else None,
                     latency_p99_ms=float(np.percentile(lat, 99)) if lat.size else None,
                     # a late agent answers the newest measurement: the steps it skipped have no answer
                     unanswered_steps=[int(x) for x in np.isnan(per_step).sum(axis=0)])
    extra.update(channel_delay_ms=sc.channel.delay_s * 1e3, channel_jitter_ms=sc.channel.jitter_s * 1e3,
                 complete=not bool(z["partial"]), dropped_messages=collect_stats(out / "logs", *more_logs),
                 bag_lost_messages=collect_stats(out / "logs", *more_logs, key="bag_lost_messages"),
                 stale_command_steps=[int(x) for x in z["stale_command_steps"]],
                 agent_restarts=[int(x) for x in (restarts if restarts is not None else np.zeros(sc.n))],
                 **(extra_summary or {}))
    return write_run(traj, out, extra=extra, plots=plots)


def stuck_agents(world, procs) -> str:
    """The log tails of the agents a failed world was still waiting for (its watchdog names
    them: "no command yet from agents [...]"), so that the cause shows in the error itself."""
    found = re.search(r"no command yet from agents \[([\d, ]+)\]", tail(world.log, 40))
    if not found:
        return ""
    waited = {int(x) for x in found.group(1).split(",")}
    shown = [p for p in procs if p.agents and waited & set(p.agents)][:STUCK_SHOWN]
    return "".join(f"\n{p.name} (waited for) ends its log with:\n{tail(p.log)}" for p in shown)
