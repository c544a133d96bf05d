"""RunOptions: how a run is launched, checked once, where the command line is parsed."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from .hosts import MAX_HOSTS
from .selection import Selection

MODES = ("lockstep", "realtime")
INTERFACES = ("ours", "lab")
EXIT_POLICIES = ("fail", "stop", "restart")


@dataclass(frozen=True)
class RunOptions:
    """Every launch option of run_formation (the command line's flags, docs/conventions.md).

    `extra_processes` are callables (env, logs) -> Proc started with the nodes, which subscribe
    to every world topic (the world waits for them); `side_processes` are started the same way
    but not waited for (a fault injector)."""

    mode: str = "lockstep"
    plots: bool = True
    record: bool = False
    timeout_s: float | None = None
    discovery_mode: str = "auto"
    agents_per_process: int = 1
    on_agent_exit: str = "fail"
    max_restarts: int = 3
    foxglove_port: int | None = None
    stale_periods: float = 3.0
    nodes: Selection | None = None
    domain_id: int | None = None
    discovery_server: str | None = None
    hosts: int = 0
    loss_pct: float = 0.0
    single_process: bool = False
    rt_priority: int | None = None
    force: bool = False  # real time: run even if the warm-up finds the rate not sustainable
    adapt_delay: bool = True  # real time, law ppc: the agents run the gain cap of their measured delay
    interface: str = "ours"  # ours, or the lab's: a pose and a cmd_vel per robot (docs/robots.md)
    stamped_cmd_vel: bool = True  # the lab interface: /<robot>/cmd_vel is TwistStamped, else Twist
    lost_tracking: tuple = ()  # the lab interface: ROBOT@T, the motion capture loses ROBOT from sim time T on
    extra_processes: tuple[Callable, ...] = field(default=())
    side_processes: tuple[Callable, ...] = field(default=())

    def __post_init__(self):
        object.__setattr__(self, "extra_processes", tuple(self.extra_processes))
        object.__setattr__(self, "side_processes", tuple(self.side_processes))
        object.__setattr__(self, "lost_tracking", tuple(self.lost_tracking))
        problem = self.problem()
        if problem:
            raise ValueError(problem)

    def problem(self) -> str | None:
        """The first thing wrong with these options, worded in the command line's terms."""
        for check in (self._ranges, self._single_process, self._hosts, self._interface):
            if why := check():
                return why
        return None

    def _ranges(self) -> str | None:
        if self.mode not in MODES:
            return f"--mode: must be one of {list(MODES)}, got {self.mode!r}"
        if self.on_agent_exit not in EXIT_POLICIES:
            return f"on_agent_exit: must be one of {list(EXIT_POLICIES)}, got {self.on_agent_exit!r}"
        if self.agents_per_process < 1:
            return "--agents-per-process must be >= 1"
        if self.max_restarts < 0:
            return "--max-restarts must be >= 0"
        if self.domain_id is not None and not 0 <= self.domain_id <= 232:
            return "--domain-id must be in 0..232"
        if not 0.0 <= self.loss_pct < 100.0:
            return "--loss-pct must be in [0, 100)"
        return None

    def _single_process(self) -> str | None:
        if self.single_process and (self.hosts or self.nodes is not None or self.agents_per_process != 1
                                    or self.on_agent_exit != "fail"):
            return ("--single-process runs every node in one process: it takes no --hosts, --nodes, "
                    "--agents-per-process or --on-agent-exit other than fail")
        return None

    def _hosts(self) -> str | None:
        if not self.hosts:
            if self.loss_pct:
                return "--loss-pct needs --hosts (loss is real: it is applied on the emulated hosts' links)"
            return None
        if self.hosts < 2:
            return "--hosts needs at least 2 hosts (the world's and one for agents)"
        if self.hosts > MAX_HOSTS:
            return f"--hosts: at most {MAX_HOSTS} (one /24 of 198.18.0.0/15, its broadcast address left out)"
        if self.extra_processes or self.side_processes or self.foxglove_port is not None or self.nodes is not None:
            return "--hosts runs the whole system itself: it takes no --nodes, --foxglove or probes"
        if self.domain_id is not None or self.discovery_server is not None or self.discovery_mode != "auto":
            return ("--hosts chooses its own domain and discovery (SUBNET over its emulated network): "
                    "it takes no --domain-id, --discovery-server or --discovery")
        return None

    def _interface(self) -> str | None:
        if self.interface not in INTERFACES:
            return f"--interface: must be one of {list(INTERFACES)}, got {self.interface!r}"
        if self.interface != "lab" and (self.lost_tracking or not self.stamped_cmd_vel):
            return "--unstamped-cmd-vel and a lost tracking need --interface lab"
        if not self.stamped_cmd_vel and self.mode == "realtime":
            return ("--unstamped-cmd-vel: a real-time world cannot tell which step a Twist answers; "
                    "use TwistStamped in real time")
        return None

    @property
    def lab(self):
        """The lab interface's settings (launcher/parameters.LabSettings), or None."""
        from .parameters import LabSettings

        return LabSettings(self.stamped_cmd_vel, self.lost_tracking) if self.interface == "lab" else None

    @property
    def markers(self) -> bool:
        """Whether the markers node draws the formation: whenever the run is recorded or streamed."""
        return self.record or self.foxglove_port is not None
