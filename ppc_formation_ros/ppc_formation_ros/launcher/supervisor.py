"""The supervisor of a started run: it polls the processes, applies the agents' exit policy
(fail, stop, restart), waits for the run's end, and stops what is left (docs/reliability.md)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .processes import TEARDOWN_CUT_SHORT, Proc, restart, stop_all, tail, wait_for_exit
from .results import stuck_agents

POLL_S = 0.05
#: the world's own verdicts, which are the run's exit code: bad input (a rate the warm-up found
#: not sustainable) and a lost loop (docs/conventions.md "Exit codes")
WORLD_VERDICTS = (2, 3)
AGENTS_END_S = 35.0  # after a complete run: how long the agents may take to end by themselves
RECORDER_END_S = 60.0  # after the world: how long the recorder may take to drain its queues


@dataclass
class Started:
    """A run's processes: `world` is the one whose end is the run's (the container's, in one
    process; None on a machine without the world)."""

    procs: list = field(default_factory=list)
    world: Proc | None = None
    recorder: Proc | None = None
    viewers: list = field(default_factory=list)


class Supervisor:
    def __init__(self, started: Started, n_agents: int, on_agent_exit: str, max_restarts: int, limit_s: float,
                 say, forks=None):
        self.run, self.on_agent_exit, self.max_restarts = started, on_agent_exit, max_restarts
        self.limit_s, self.say, self.forks = limit_s, say, forks
        self.restarts = np.zeros(n_agents, dtype=int)
        self.gone: set[int] = set()  # ids of agent processes done, or stopped under the policy
        self.t0 = time.monotonic()

    # ------------------------------------------------------------------------------ the run
    def supervise(self) -> int:
        """Poll until the run ends; its exit code so far (0, or 1 if it failed)."""
        code = 0
        while self._running():
            if self.forks is not None and self.forks.failure():
                break  # reported below
            if self._poll_once():
                code = 1
                break
            if time.monotonic() - self.t0 > self.limit_s:
                self.say(f"the run did not finish within {self.limit_s:g} s")
                code = 1
                break
            time.sleep(POLL_S)
        return max(code, self._ended_badly())

    def _running(self) -> bool:
        run = self.run
        if run.world is not None:
            return run.world.returncode is None
        # without the world: until our agents (and a recorder) end by themselves; the leader and
        # the viewers never do, and are stopped then (docs/multi_host.md)
        ending = [p for p in run.procs if p.agents or p is run.recorder] or run.procs
        return any(p.returncode is None and id(p) not in self.gone for p in ending)

    def _poll_once(self) -> bool:
        """One look at every process but the world; True if the run must stop (failed)."""
        failed = False
        for idx, p in enumerate(self.run.procs):
            if p is self.run.world or p.returncode is None or id(p) in self.gone:
                continue
            if p.agents and p.exited_well:  # it answered the last step: done
                self.gone.add(id(p))
            elif not p.agents:
                if not p.exited_well:
                    self.say(f"{p.name} exited early with code {p.returncode}:\n{tail(p.log)}")
                    failed = True
            else:
                failed = self._agent_exited(idx, p) or failed
        return failed

    def _agent_exited(self, idx: int, p: Proc) -> bool:
        """The exit policy for an agent process that ended early; True if the run fails."""
        code, ids = p.returncode, ", ".join(map(str, p.agents))
        first = p.agents[0] - 1
        if self.on_agent_exit == "restart" and self.restarts[first] < self.max_restarts:
            self.run.procs[idx] = restart(p)
            self.restarts[np.asarray(p.agents) - 1] += 1
            self.say(f"{p.name} exited with code {code}: restarted it (restart {self.restarts[first]} "
                     f"of at most {self.max_restarts}); agent {ids} continues with its funnel of t = 0")
            return False
        if self.on_agent_exit == "stop":
            self.gone.add(id(p))
            self.say(f"{p.name} exited with code {code}: agent {ids} stands still (--on-agent-exit stop), "
                     f"the others go on")
            return False
        why = (f"it was restarted {self.max_restarts} times already" if self.on_agent_exit == "restart"
               else "--on-agent-exit fail")
        self.say(f"{p.name} exited with code {code} ({why}): stopping the run\n{tail(p.log)}")
        return True

    def _ended_badly(self) -> int:
        """1, said, if the fork server or the world failed."""
        world = self.run.world
        if self.forks is not None and (why := self.forks.failure()):
            self.say(why)
            return 1
        if world is not None and world.returncode in WORLD_VERDICTS:
            self.say(world_error(world))
            return world.returncode
        if world is not None and world.returncode is not None and not world.exited_well:
            self.say(f"{world.name} failed with exit code {world.returncode}:\n{tail(world.log)}"
                     f"{stuck_agents(world, self.run.procs)}")
            return 1
        return 0

    # ------------------------------------------------------------------------------ the end
    def wait_for_end(self) -> None:
        """After the world: the recorder drains by itself; the viewers are stopped (they draw
        until then), and the agents end by themselves once the world's readers have left."""
        run = self.run
        world_well = run.world is None or run.world.exited_well
        if run.recorder is not None and world_well:
            wait_for_exit([run.recorder], RECORDER_END_S, POLL_S)
        if run.world is not None and run.world.exited_well:
            stop_all(run.viewers, self.say)
            wait_for_exit([p for p in run.procs if p.agents], AGENTS_END_S, POLL_S)


def world_error(world: Proc) -> str:
    """The world's own one-line verdict (its "error:" line), else its log's tail."""
    for line in reversed(tail(world.log, 40).splitlines()):
        if "] error: " in line:
            return line.split("] error: ", 1)[1]
    return f"{world.name} exited with code {world.returncode}:\n{tail(world.log)}"


def stop_run(run: Started, say) -> None:
    """Stop what still runs, the recorder last: the others' writers first wait for it to
    acknowledge what they sent (nodes/spin.py), so that a stopped run's bag holds all of it."""
    stop_all([p for p in run.procs if p is not run.recorder], say)
    stop_all([p for p in run.procs if p is run.recorder], say)


def final_code(run: Started, on_agent_exit: str, code: int, say) -> int:
    """The run's exit code once every process has ended: a process that failed outside the
    exit policy fails the run; one that needed SIGTERM or SIGKILL after the run's work was
    done is reported by stop_all, and does not."""
    if cut_short := [p.name for p in run.procs if p.returncode == TEARDOWN_CUT_SHORT]:
        say(f"rclpy's teardown hung in {', '.join(cut_short)} after the work was done: cut short "
            f"(nodes/spin.py; the stacks are in the logs)")
    for p in run.procs:
        rc = p.returncode
        if p.exited_well or (p.agents and on_agent_exit != "fail" and rc is not None):
            continue
        if p is run.world and rc in WORLD_VERDICTS:
            continue  # said and counted by the supervisor
        if p.killed_with is None and rc is not None and not (p.asked_to_stop and rc in (-2, 130)):
            if code == 0:
                say(f"{p.name} failed with exit code {rc}:\n{tail(p.log)}")
            code = 1
    return code
