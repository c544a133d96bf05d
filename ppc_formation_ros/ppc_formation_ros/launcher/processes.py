"""Starting, signalling and stopping a run's processes (each in its own process group, setsid, so that a
signal reaches the whole process group).

On Linux every child also asks the kernel for SIGTERM when the launcher dies
(PR_SET_PDEATHSIG): a launcher killed hard must not leave nodes running on a domain whose lock
it no longer holds, where the next run would meet them.

Within a run (`fork_server`), start_process forks the node processes from the run's fork
server instead of starting each interpreter anew (launcher/forkserver.py): the same processes,
signals, logs and exit codes, without each one importing numpy and rclpy again.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from . import forkserver
from .executables import node_command

SIGINT_GRACE_S = 5.0  # after SIGINT, so long without any process ending (then SIGTERM)
SIGINT_MAX_S = 60.0  # and at most this long in all, however many end
SIGTERM_GRACE_S = 3.0
#: the exit status of a node process whose work ended well but whose rclpy teardown hung, and
#: which nodes/spin.bounded_teardown ended by SIGALRM: a clean exit, reported by the launcher
TEARDOWN_CUT_SHORT = -signal.SIGALRM


_local = threading.local()


@contextlib.contextmanager
def fork_server(env: dict, logs: Path, label: str):
    """Within the block, this thread's start_process forks its node processes from one server
    that imported the node modules once (launcher/forkserver.py); stopped at the block's end.
    Where Linux lacks what it needs (pidfd_open, from 5.3), each process starts on its own."""
    if not forkserver.supported():
        yield None
        return
    server = forkserver.ForkServer(env, logs / "forkserver.log", label, preexec_fn=die_with_parent)
    previous, _local.server = getattr(_local, "server", None), server
    try:
        yield server
    finally:
        _local.server = previous
        server.close()


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log: Path
    cmd: list = field(default_factory=list)
    env: dict = field(default_factory=dict)
    launch: Callable | None = None  # launch(fh) starts it again (restart)
    killed_with: str | None = None
    asked_to_stop: bool = False  # we sent it SIGINT: dying of that signal is a clean stop
    agents: tuple = ()  # the agent ids this process runs

    @property
    def returncode(self):
        return self.popen.poll()

    @property
    def exited_well(self) -> bool:
        """It ended by itself with 0, or with its work done and its teardown cut short."""
        return self.returncode in (0, TEARDOWN_CUT_SHORT)


def start_process(name, module, ros_args, env, logs: Path, stdout=None, script: Path | None = None,
                  extra_args=(), agents=()) -> Proc:
    """Start `python -m module [extra_args] --ros-args ...` (or `python script ...`) in its own
    process group (setsid), its output appended to logs/<name>.log."""
    args = [*extra_args, "--ros-args", *ros_args]
    cmd = [*([sys.executable, str(script)] if script else node_command(module)), *args]
    server = getattr(_local, "server", None)
    if server is None:
        return _popen(name, cmd, env, logs / f"{name}.log", stdout, agents)

    def launch(fh):
        return server.spawn(argv=args, env=env, cmdline=cmd, stdout=(stdout or fh).fileno(), stderr=fh.fileno(),
                            **({"script": str(script)} if script else {"module": module}))

    return _start(name, launch, cmd, env, logs / f"{name}.log", agents)


def start_command(name, cmd, env, log: Path, stdout=None) -> Proc:
    """Start any command the same way (its own process group, dying with the launcher)."""
    return _popen(name, list(cmd), env, log, stdout, ())


def restart(p: Proc) -> Proc:
    """The same command and environment again, appending to the same log."""
    with open(p.log, "a") as fh:
        fh.write(f"\n--- restarted after exit code {p.returncode} ---\n")
    if p.launch is not None:
        return _start(p.name, p.launch, p.cmd, p.env, p.log, p.agents)
    return _popen(p.name, p.cmd, p.env, p.log, None, p.agents)


def die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the launcher's thread exits (Linux only)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _popen(name, cmd, env, log: Path, stdout, agents) -> Proc:
    fh = open(log, "a")
    popen = subprocess.Popen(cmd, env=env, stdout=stdout if stdout is not None else fh, stderr=fh,
                             stdin=subprocess.DEVNULL, start_new_session=True,
                             preexec_fn=die_with_parent if sys.platform.startswith("linux") else None)
    fh.close()
    return Proc(name, popen, log, list(cmd), dict(env), agents=tuple(agents))


def _start(name, launch, cmd, env, log: Path, agents) -> Proc:
    with open(log, "a") as fh:
        popen = launch(fh)
    return Proc(name, popen, log, list(cmd), dict(env), launch=launch, agents=tuple(agents))


def stop_all(procs: list[Proc], report) -> None:
    """SIGINT every live process; SIGTERM once none has ended for SIGINT_GRACE_S (or after
    SIGINT_MAX_S), then SIGKILL after SIGTERM_GRACE_S. Report escalations."""
    live = [p for p in procs if p.returncode is None]
    for sig, grace, label in ((signal.SIGINT, SIGINT_GRACE_S, None), (signal.SIGTERM, SIGTERM_GRACE_S, "SIGTERM"),
                              (signal.SIGKILL, 5.0, "SIGKILL")):
        if not live:
            return
        if sig == signal.SIGKILL:  # first ask for every stack, for the log (nodes/spin.py)
            for p in live:
                send(p, signal.SIGUSR1)
            time.sleep(0.5)
        for p in live:
            if label:
                p.killed_with = label
            p.asked_to_stop = True
            send(p, sig)
        now = time.monotonic()
        deadline, cap = now + grace, now + SIGINT_MAX_S
        while live and time.monotonic() < deadline:
            still = [p for p in live if p.returncode is None]
            if sig == signal.SIGINT and len(still) < len(live):
                # still closing, one after another: 100 processes on 2 cores took longer than
                # the grace in all (each one's goodbye is work for every other), so the grace
                # counts from the last process that ended
                deadline = min(cap, time.monotonic() + grace)
            live = still
            time.sleep(0.02)
        if label and (escalated := [p for p in procs if p.killed_with == label]):
            report(f"had to send {label} to: {', '.join(p.name for p in escalated)}")


def wait_for_exit(procs, timeout_s: float, poll_s: float = 0.05) -> None:
    """Wait until every one of `procs` has exited by itself, or `timeout_s` has passed."""
    deadline = time.monotonic() + timeout_s
    while any(p.returncode is None for p in procs) and time.monotonic() < deadline:
        time.sleep(poll_s)


def send(p: Proc, sig) -> None:
    try:
        os.killpg(p.popen.pid, sig)
    except ProcessLookupError:
        pass


def tail(path: Path, lines: int = 8) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""
