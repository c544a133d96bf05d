"""run_formation(): one run of the multi-process system, from its options to its run directory.

The steps, each in its own module: the options (options.py), the plan (plan.py: processes,
discovery, environments), the processes (processes.py, started from the run's fork server),
their supervision and exit policy (supervisor.py), and the results (results.py: DIR/summary.json
and DIR/trajectory.npz from the world's ground truth, with the offline simulator's code).
`--hosts K` hands the run to multi_host.py, which runs K partial launches of this one.
"""
from __future__ import annotations

import contextlib
import json
import shutil
import sys
from pathlib import Path

import numpy as np

from ..core.scenario import Scenario
from .environment import isolated_env, unique_domain
from .forkserver import ForkServerError
from .options import RunOptions
from .parameters import loop_settings, start_timeout, write_parameters
from .plan import (Environments, Plan, agent_process_args, agent_process_name, container_args, discovery_env,
                   environments, make_plan)
from .processes import fork_server, start_process
from .results import RunResult, bag_lacks, feasibility_report, report_summary, write_live_run
from .supervisor import Started, Supervisor, final_code, stop_run
from .viewers import start_viewers
from . import discovery


def run_formation(sc: Scenario, mode: str, out: Path, report=print, **options) -> RunResult:
    """Run the system; `options` are RunOptions' fields (ValueError, exit 2, if they are bad)."""
    opts = options.pop("opts", None) or RunOptions(mode=mode, **options)
    if opts.hosts:
        from .multi_host import run_on_hosts

        return run_on_hosts(sc, opts, Path(out), report)
    return _run_here(make_plan(sc, opts), Path(out), report)


def time_limit(plan: Plan) -> float:
    """The wall time after which a run that has not ended fails."""
    sc, given = plan.sc, plan.opts.timeout_s
    if given is not None:
        return given
    return start_timeout(plan.n_procs) + 60.0 + 20.0 * sc.duration * max(1.0, sc.rate_hz / 1000.0)


def prepare_dir(out: Path) -> Path:
    """DIR and DIR/logs, without a previous run's funnels, counts and world output (DIR is
    touched only once the command line is known to be good). Returns the world's output file."""
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    for stale in (out / "state", logs / "stats"):
        shutil.rmtree(stale, ignore_errors=True)
    world_out = out / "world.npz"
    world_out.unlink(missing_ok=True)
    return world_out


def _run_here(plan: Plan, out: Path, report) -> RunResult:
    sc, opts = plan.sc, plan.opts
    world_out = prepare_dir(out)
    logs = out / "logs"
    result = RunResult(exit_code=0)

    def say(msg):
        result.messages.append(msg)
        report(msg)

    supervisor = None
    interrupted = False
    with contextlib.ExitStack() as stack:
        domain = opts.domain_id if opts.domain_id is not None else stack.enter_context(unique_domain())
        env = isolated_env(domain)
        # started first, so that its imports overlap the feasibility report's work
        forks = None if opts.single_process else stack.enter_context(fork_server(env, logs, str(out)))
        for line in [*feasibility_report(sc, opts.mode, out), *([plan.scheduling_note] if plan.scheduling_note else [])]:
            say(line)
        env = discovery_env(plan, env, out)
        bag_dir = out / "bag"
        if opts.record and bag_dir.exists():
            shutil.rmtree(bag_dir)
        params = write_parameters(sc, opts.mode, out, world_out, len(opts.extra_processes),
                                  bag_dir if opts.record else None, opts.on_agent_exit, opts.markers,
                                  opts.foxglove_port, opts.stale_periods, plan.n_procs,
                                  loop_settings(sc, opts.mode, opts.force, opts.adapt_delay), opts.lab)
        started = Started()
        try:
            server = None
            if plan.discovery == "server":
                server = discovery.DiscoveryServer(logs / "discovery_server.log")
                stack.callback(server.stop)  # once every process has stopped (the finally below)
                say(f"discovery: a Fast DDS Discovery Server on {server.address} for {plan.n_procs} processes "
                    f"(LOCALHOST holds {discovery.LOCALHOST_MAX_PROCESSES}); its log is {server.log}")
            start_processes(plan, environments(plan, env, server), ["--params-file", str(params)], logs, started)
            say(started_line(plan, started, domain, logs))
            supervisor = Supervisor(started, sc.n, opts.on_agent_exit, opts.max_restarts, time_limit(plan), say,
                                    forks)
            result.exit_code = supervisor.supervise()
            supervisor.wait_for_end()
        except KeyboardInterrupt:
            interrupted = True
            say("interrupted: stopping every process")
        except ForkServerError as err:  # a process could not be started: the machine's fault, not the run's
            say(f"could not start the run's processes: {err}")
            result.exit_code = 1
        finally:
            stop_run(started, say)
    result.exit_code = final_code(started, opts.on_agent_exit, result.exit_code, say)
    if interrupted:
        result.exit_code = 130
    restarts = supervisor.restarts if supervisor is not None else np.zeros(sc.n, dtype=int)
    (logs / "launcher.json").write_text(json.dumps({"agent_restarts": restarts.tolist()}))  # for --hosts
    if plan.selection.world:
        _write_results(plan, world_out, out, restarts, result, say)
    return result


def start_processes(plan: Plan, envs: Environments, common: list[str], logs: Path, run: Started) -> None:
    """Start this machine's part of the run into `run` (what started before a failure is
    stopped with the rest): the agents first, the world last (it waits for every other endpoint
    before its first step)."""
    sc, opts, sel = plan.sc, plan.opts, plan.selection
    for group in plan.local_groups:
        ros_args, extra = agent_process_args(group, common, bridge=opts.lab is not None)
        run.procs.append(start_process(agent_process_name(group), "ppc_formation_ros.nodes.agent", ros_args,
                                       envs.agent, logs, agents=group, extra_args=extra))
    if sc.leader is not None and sel.leader and not opts.single_process:
        run.procs.append(start_process("leader", "ppc_formation_ros.nodes.leader", common, envs.agent, logs))
    for factory in (*opts.extra_processes, *opts.side_processes):
        run.procs.append(factory(envs.tool, logs))
    if sel.viewers:
        run.viewers = start_viewers(start_process, common, envs.tool, logs, plan.markers_process, opts.foxglove_port)
    run.procs += run.viewers
    if opts.single_process:
        run.world = start_process("container", "ppc_formation_ros.nodes.container", common, envs.loop, logs,
                                  stdout=sys.stdout, extra_args=container_args(sc, opts.record, opts.markers,
                                                                               opts.lab is not None))
        run.procs.append(run.world)
        return
    if opts.record and sel.recorder:
        run.recorder = start_process("recorder", "ppc_formation_ros.nodes.recorder", common, envs.loop, logs,
                                     extra_args=["--markers"] if opts.markers else [])
        run.procs.append(run.recorder)
    if sel.world:
        run.world = start_process("world", "ppc_formation_ros.nodes.world", common, envs.loop, logs, stdout=sys.stdout)
        run.procs.append(run.world)


def started_line(plan: Plan, run: Started, domain: int, logs: Path) -> str:
    sc, opts = plan.sc, plan.opts
    here = "" if plan.everything else f" (--nodes {plan.selection.text()} of the run)"
    layout = ("all nodes in one" if opts.single_process
              else f"{len(plan.local_groups)} for {len(plan.selection.agents)} of {sc.n} agents")
    return (f"started {len(run.procs)} processes ({layout}){here} on ROS_DOMAIN_ID {domain} ({opts.mode}, "
            f"{sc.rate_hz:g} Hz, {sc.duration:g} s, discovery {plan.discovery}); logs in {logs}")


def _write_results(plan: Plan, world_out: Path, out: Path, restarts, result: RunResult, say) -> None:
    """The run directory from the world's output, and the lines about its faults."""
    if world_out.exists():
        result.summary = s = write_live_run(plan.sc, world_out, out, plan.opts.plots, restarts,
                                            extra_summary=dict(rt_priority=plan.priority))
        report_summary(s, plan.sc, say)
        if (line := bag_lacks(s)) and result.exit_code == 0:
            say(line)
            result.exit_code = 1
    elif result.exit_code == 0:
        say("the world finished without writing its output")
        result.exit_code = 1
