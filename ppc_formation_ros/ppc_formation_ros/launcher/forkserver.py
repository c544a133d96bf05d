"""The launcher's side of a run's fork server (the server: nodes/forkserver.py).

Every node process of a run is forked from one server process that imported the node modules
once, instead of each importing numpy, rclpy and our code itself (0.35-0.5 s of a core each,
6-7 processes for the pentagon and 101 at n = 100, on 2 cores). Each child is still its own
process: its own process group (setsid), log, environment, exit code and command line, signalled, killed and
restarted as before (launcher/processes.py).

The server is started by the run's thread with the run's environment, and is stopped with the
run. Nothing here imports rclpy.
"""
from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from .executables import node_command

MODULE = "ppc_formation_ros.nodes.forkserver"
#: bytes of command line the server keeps for its children's (nodes/forkserver.py): longer than
#: any node's command, `--agents 1,...,200` and the parameter file's path included
ROOM = 8192
READY_TIMEOUT_S = 120.0  # its imports: 0.5 s here, much longer on a machine 100 processes load
MAX_MESSAGE = 1 << 16


class ForkServerError(RuntimeError):
    pass


class Child:
    """A forked node process, as much of subprocess.Popen as the launcher uses."""

    def __init__(self, server: ForkServer, pid: int):
        self._server = server
        self.pid = pid

    @property
    def returncode(self):
        return self.poll()

    def poll(self):
        return self._server.exit_code(self.pid)

    def wait(self, timeout: float | None = None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
            time.sleep(0.02)
        return code


class ForkServer:
    """Start the server now (its imports run while the launcher goes on); `spawn` waits for it.
    `preexec_fn` runs in the server before exec (the launcher's: die with the launcher)."""

    def __init__(self, env: dict, log: Path, label: str, preexec_fn=None):
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.log = log
        cmd = [*node_command(MODULE), "--fd", str(theirs.fileno()), "--room", "." * ROOM, label]
        with open(log, "a") as fh:
            self._popen = subprocess.Popen(cmd, env=env, stdout=fh, stderr=fh, stdin=subprocess.DEVNULL,
                                           pass_fds=[theirs.fileno()], start_new_session=True,
                                           preexec_fn=preexec_fn)
        theirs.close()
        self._sock = ours
        self._lock = threading.Lock()  # one request at a time: its descriptors are the next message's
        self._replies: queue.Queue = queue.Queue()
        self._codes: dict[int, int] = {}
        self._gone = False
        self._closing = False
        self._ready = False  # its first message, {"ready": pid}, not yet taken
        self._reader = threading.Thread(target=self._read, name="forkserver", daemon=True)
        self._reader.start()

    def spawn(self, *, argv: list, env: dict, cmdline: list, stdout: int, stderr: int,
              module: str | None = None, script: str | None = None) -> Child:
        """Fork `python -m module argv...` (or `python script argv...`) with exactly `env`, its
        stdout and stderr the given descriptors; returns once it has its own process group (setsid)."""
        request = {"argv": list(argv), "env": dict(env), "cmdline": list(cmdline),
                   **({"module": module} if module else {"script": str(script)})}
        with self._lock:
            if not self._ready:
                self._reply(READY_TIMEOUT_S, "ready")
                self._ready = True
            try:
                socket.send_fds(self._sock, [json.dumps(request).encode()], [stdout, stderr])
            except OSError as err:
                raise ForkServerError(f"the fork server is gone ({err}); its log: {self.log}") from None
            reply = self._reply(30.0, "pid")
        return Child(self, reply["pid"])

    def exit_code(self, pid: int):
        code = self._codes.get(pid)
        if code is None and self._gone and not _alive(pid):
            return -signal.SIGTERM  # the server died first: its children got PR_SET_PDEATHSIG
        return code

    def failure(self) -> str | None:
        """Why the run cannot trust its processes: the server ended before the launcher closed it
        (killed, or crashed), and the kernel sent each of its children SIGTERM."""
        code = self._popen.poll()
        if code is None or self._closing:
            return None
        return (f"the fork server exited with code {code} during the run, and its node processes were sent "
                f"SIGTERM with it; its log: {self.log}")

    def close(self, timeout: float = 5.0) -> None:
        """Stop the server: any child still running dies with it (SIGTERM)."""
        self._closing = True
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        try:
            self._popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._popen.kill()
            self._popen.wait()
        self._reader.join(timeout=timeout)
        self._sock.close()

    def _reply(self, timeout: float, key: str) -> dict:
        try:
            reply = self._replies.get(timeout=timeout)
        except queue.Empty:
            raise ForkServerError(f"the fork server did not answer within {timeout:g} s; its log: {self.log}") from None
        if reply is None:
            raise ForkServerError(f"the fork server exited with code {self._popen.poll()}; its log: {self.log}")
        if key not in reply:
            raise ForkServerError(f"the fork server could not start the process: {reply.get('error', reply)}")
        return reply

    def _read(self) -> None:
        while True:
            try:
                data = self._sock.recv(MAX_MESSAGE)
            except OSError:
                data = b""
            if not data:
                break
            message = json.loads(data)
            if "exited" in message:
                self._codes[message["exited"]] = message["code"]
            else:
                self._replies.put(message)
        self._gone = True
        self._replies.put(None)


def supported() -> bool:
    """Linux with pidfd_open (5.3 on), which the server waits on its children with."""
    if not sys.platform.startswith("linux") or not hasattr(os, "pidfd_open"):
        return False
    try:
        os.close(os.pidfd_open(os.getpid()))
    except OSError:
        return False
    return True


def _alive(pid: int) -> bool:
    """Whether `pid` still runs: a zombie does not (a container's init may never reap the
    orphans of a dead server)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")
