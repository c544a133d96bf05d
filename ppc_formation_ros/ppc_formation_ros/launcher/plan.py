"""A run's plan: the processes this machine starts, how they discover each other, and the
environment each kind of process gets. Nothing here starts a process."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ppc_formation_msgs_py import topics

from ..core.scenario import Scenario
from ..runtime import scheduling
from . import discovery
from .options import RunOptions
from .selection import Selection


def agent_groups(n: int, per_process: int) -> list[list[int]]:
    """Agent ids 1..n in consecutive groups of `per_process`."""
    return [list(range(a, min(a + per_process, n + 1))) for a in range(1, n + 1, per_process)]


@dataclass(frozen=True)
class Plan:
    sc: Scenario
    opts: RunOptions
    selection: Selection  # the parts of the run this machine starts
    groups: list  # every agent process's ids, on every machine
    local_groups: list  # those this machine starts
    n_procs: int  # the run's ROS processes, on every machine
    discovery: str  # localhost, server, subnet or external server
    markers_process: bool  # the markers node in a process of its own (a recorded run's rides in the recorder's)
    priority: int  # SCHED_FIFO priority of the control loop, 0: normal scheduling
    scheduling_note: str | None

    @property
    def everything(self) -> bool:
        return self.selection.is_everything(self.sc.n)


def ros_processes(sc: Scenario, opts: RunOptions, part: Selection, agent_processes: list,
                  markers_process: bool) -> int:
    """The ROS processes that `part` of the run starts (probes go with every part)."""
    probes = len(opts.extra_processes) + len(opts.side_processes)
    foxglove = int(opts.foxglove_port is not None)
    if opts.single_process:
        return 1 + probes + foxglove
    return (len(agent_processes) + int(part.world) + int(sc.leader is not None and part.leader)
            + int(opts.record and part.recorder) + probes + ((int(markers_process) + foxglove) if part.viewers else 0))


def make_plan(sc: Scenario, opts: RunOptions) -> Plan:
    """The plan of a run on one machine; ValueError (exit 2) for a combination it cannot run."""
    if opts.mode == "lockstep":
        sc.channel.whole_steps(sc.rate_hz)  # lockstep delays by whole steps: ScenarioError (exit 2) if not
    if opts.interface == "lab" and not (sc.channel.zero and sc.leader is None):
        raise ValueError("--interface lab takes no modelled channel delay (--delay-ms) and no leader")
    sel = opts.nodes if opts.nodes is not None else Selection.everything(sc.n)
    if not sel.is_everything(sc.n) and opts.domain_id is None:
        raise ValueError("a partial launch (--nodes) needs --domain-id, the same on every machine of the run")
    markers_process = opts.markers and not opts.record and not opts.single_process
    priority, note = scheduling.control_priority(opts.rt_priority, opts.mode)  # ValueError (exit 2) if refused
    groups = agent_groups(sc.n, opts.agents_per_process)
    n_procs = ros_processes(sc, opts, Selection.everything(sc.n), groups, markers_process)
    how = "external server" if opts.discovery_server else discovery.choose(opts.discovery_mode, n_procs)
    local = [] if opts.single_process else [g for g in groups if set(g) <= sel.agents]
    if not opts.single_process and sum(map(len, local)) != len(sel.agents):
        raise ValueError(f"--nodes: agents {sorted(sel.agents)} split a group of --agents-per-process "
                         f"{opts.agents_per_process}; select whole groups")
    here = ros_processes(sc, opts, sel, local, markers_process)
    if here > (cap := discovery.max_processes(how)):
        need = -(-len(sel.agents) // (cap - (here - len(local))))
        raise ValueError(f"{here} ROS processes on this machine: one ROS domain holds at most {cap} here "
                         f"(Fast DDS's ports, discovery {how}); group the agents with --agents-per-process "
                         f"{max(need, 2)} or more")
    return Plan(sc=sc, opts=opts, selection=sel, groups=groups, local_groups=local, n_procs=n_procs,
                discovery=how, markers_process=markers_process, priority=priority, scheduling_note=note)


@dataclass(frozen=True)
class Environments:
    agent: dict  # the agents and the leader
    tool: dict  # recorders, probes and viewers (super clients on a Discovery Server)
    loop: dict  # the world (or the one-process container) and the recorder


def discovery_env(plan: Plan, env: dict, out: Path) -> dict:
    """The run's environment with its discovery profile (written to DIR/fastdds_profiles.xml)."""
    profiles = out / "fastdds_profiles.xml"
    if plan.discovery in ("subnet", "external server"):
        return discovery.network_env(env, profiles, server=plan.opts.discovery_server)
    return discovery.loopback_env(env, profiles, agents=plan.sc.n, server=plan.discovery == "server")


def environments(plan: Plan, env: dict, server) -> Environments:
    """Each kind of process's environment: discovery clients or super clients, and the control
    loop's scheduling priority for the agents, the world and the recorder, which must keep up."""
    agent = server.client_env(env) if server else env
    tool = server.client_env(env, super_client=True) if server else discovery.super_client(env)
    control = {scheduling.ENV: str(plan.priority)} if plan.priority else {}
    return Environments(agent=dict(agent, **control), tool=tool, loop=dict(tool, **control))


def agent_process_name(group: list[int]) -> str:
    return f"agent_{group[0]}" if len(group) == 1 else f"agents_{group[0]}-{group[-1]}"


def agent_process_args(group: list[int], common: list[str], bridge: bool = False) -> tuple[list[str], list[str]]:
    """(ROS arguments, extra arguments) of one agent process: a single agent runs in its namespace;
    `bridge`: each agent's pose bridge rides in its process (the lab interface)."""
    more = ["--bridge"] if bridge else []
    if len(group) == 1:
        return ["-r", f"__ns:={topics.agent_namespace(group[0])}", *common], more
    return list(common), ["--agents", ",".join(map(str, group)), *more]


def container_args(sc: Scenario, record: bool, markers: bool, bridge: bool = False) -> list[str]:
    """nodes/container.py's arguments for every node of the run."""
    return (["--agents", ",".join(map(str, range(1, sc.n + 1)))] + (["--leader"] if sc.leader is not None else [])
            + (["--recorder"] if record else []) + (["--markers"] if markers else [])
            + (["--bridge"] if bridge else []))
