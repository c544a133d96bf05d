"""A run's fork server: one process that imports the node modules once (numpy, rclpy, the
message types and our code: 0.35-0.5 s of a core), then forks every node process of the run
from that state, each still its own process, process group (setsid), log and exit code.

Started by the launcher (launcher/forkserver.py), which speaks to it over a Unix socket given
as `--fd N`. It never initializes rclpy or creates a participant: a child starts ROS itself,
under the environment the launcher asked for, as `python -m <module>` would.

Protocol: one JSON object per message of a SOCK_SEQPACKET socket (the launcher's side:
launcher/forkserver.py), one request at a time:
- the server says {"ready": its pid} once it has imported PRELOAD;
- the launcher sends {"module": "..."} (or "script": a path), "argv", "env" and "cmdline" (the
  command it stands for), with two descriptors, the child's stdout and stderr. The server
  answers {"pid": P} once the child has its own process group (setsid: so that a signal to it
  cannot miss it), or {"error": "..."};
- the server sends {"exited": P, "code": C} when a child ends (C as subprocess's returncode:
  negative for a signal);
- the server ends when the launcher closes the socket (or dies), and its children are sent
  SIGTERM by the kernel then (PR_SET_PDEATHSIG), as every node process is when the launcher
  dies (launcher/processes.py).

A child: a new process group (setsid); stdin /dev/null; the given stdout and stderr; exactly the given
environment; `sys.argv` and its command line (`ps`, `/proc/PID/cmdline`, `pgrep -f`) those of
`python -m <module> ...`, so that it reads as the process it stands for. It then runs the module
as `__main__` and ends with its exit code, as the interpreter would (a SystemExit's code, 1
after an uncaught exception, death by SIGINT after an uncaught KeyboardInterrupt).
"""
from __future__ import annotations

import argparse
import atexit
import ctypes
import importlib
import json
import os
import runpy
import selectors
import signal
import socket
import sys
import traceback
import warnings

from .spin import exit_process

#: imported before the first fork: every module a node process starts from
PRELOAD = (
    "ppc_formation_ros.nodes.agent",
    "ppc_formation_ros.nodes.world",
    "ppc_formation_ros.nodes.leader",
    "ppc_formation_ros.nodes.recorder",
    "ppc_formation_ros.nodes.container",
)
MAX_MESSAGE = 1 << 20  # one request's JSON: its environment is most of it
PR_SET_PDEATHSIG = 1


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="forkserver", description=__doc__.split("\n\n")[0])
    ap.add_argument("--fd", type=int, required=True, help="the launcher's end of the socket")
    ap.add_argument("--room", default="", help="padding: room in the command line for a child's")
    ap.add_argument("label", nargs="*", help="names the run in `ps` (its logs directory)")
    args = ap.parse_args(argv)
    _set_command_line(_without_room(open("/proc/self/cmdline", "rb").read().decode()))
    sock = socket.socket(fileno=args.fd)
    for module in PRELOAD:
        try:
            importlib.import_module(module)
        except Exception:  # a node that needs it fails in its own process, in its own log
            print(f"forkserver: could not preload {module} (a process that runs it imports it itself):",
                  file=sys.stderr)
            traceback.print_exc()
    _send(sock, {"ready": os.getpid()})
    serve(sock)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)  # no finalization: nothing of the imported state needs it


def serve(sock: socket.socket) -> None:
    """Fork a child for every request, report every child's end, and return once the launcher
    has closed its end. Children still running then are the launcher's to stop: they die with
    this process (PR_SET_PDEATHSIG), as a node process dies with the launcher."""
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ, None)
    while True:
        for key, _ in sel.select():
            if key.data is not None:  # a child's pidfd: it ended
                sel.unregister(key.fileobj)
                os.close(key.fileobj)
                _, status = os.waitpid(key.data, 0)
                _send(sock, {"exited": key.data, "code": os.waitstatus_to_exitcode(status)})
                continue
            try:
                data, fds, _, _ = socket.recv_fds(sock, MAX_MESSAGE, 2)
            except OSError:
                data, fds = b"", []
            if not data:
                return
            try:
                pid = _fork(json.loads(data), fds, sock, sel)
                sel.register(os.pidfd_open(pid), selectors.EVENT_READ, pid)
            except (OSError, ValueError, KeyError) as err:
                _send(sock, {"error": f"{type(err).__name__}: {err}"})
            else:
                _send(sock, {"pid": pid})
            finally:
                for fd in fds:
                    os.close(fd)


def _fork(request: dict, fds: list, sock: socket.socket, sel) -> int:
    """Fork, and return the child's pid once it has its process group. The wait also paces a
    large run's start: answering at once made every fork wait behind every child still starting
    (docs/performance.md, "tried and not kept")."""
    if len(fds) != 2:
        raise ValueError(f"a request carries 2 descriptors (stdout, stderr), not {len(fds)}")
    sys.stdout.flush()
    sys.stderr.flush()
    ready_r, ready_w = os.pipe()
    pid = os.fork()
    if pid:
        os.close(ready_w)
        os.read(ready_r, 1)  # b"" if it died first: its end is then reported as any other
        os.close(ready_r)
        return pid
    code = 1
    try:
        os.close(ready_r)
        for key in list(sel.get_map().values()):  # the server's: the socket and its siblings' pidfds
            if key.data is not None:
                os.close(key.fileobj)
        sel.close()
        sock.close()
        code = _child(request, fds, ready_w)
    except BaseException:  # the child must never return into the server's loop
        traceback.print_exc()
    finally:
        _end(code)
    return 0  # never reached


def _child(request: dict, fds: list, ready_w: int) -> int:
    os.setsid()
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)  # as every node process: dies with its parent
    os.write(ready_w, b".")
    os.close(ready_w)
    stdout, stderr = fds
    devnull = os.open(os.devnull, os.O_RDONLY)
    for src, dst in ((devnull, 0), (stdout, 1), (stderr, 2)):
        os.dup2(src, dst)
    for fd in (devnull, stdout, stderr):
        os.close(fd)
    os.environ.clear()
    os.environ.update(request["env"])
    _set_command_line(request["cmdline"])
    target = request.get("module") or request["script"]
    sys.argv = [target, *request["argv"]]
    try:
        if "module" in request:
            with warnings.catch_warnings():  # it is in sys.modules: PRELOAD imported it, as it should
                warnings.filterwarnings("ignore", "'.*' found in sys.modules after import of package",
                                        RuntimeWarning)
                runpy.run_module(request["module"], run_name="__main__", alter_sys=True)
        else:
            sys.path.insert(0, os.path.dirname(os.path.abspath(target)))
            runpy.run_path(target, run_name="__main__")
        return 0
    except SystemExit as done:
        if done.code is None or isinstance(done.code, int):
            return done.code or 0
        print(done.code, file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # as the interpreter: the traceback, then death by SIGINT
        traceback.print_exc()
        sys.stderr.flush()
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGINT)
        return 130
    except BaseException:  # as the interpreter: the traceback, then exit 1
        traceback.print_exc()
        return 1


def _end(code: int) -> None:
    """What the interpreter does at its end that matters here (atexit, then the flushed streams
    of spin.exit_process), then the exit: the server's own finalization is not the child's."""
    try:
        atexit._run_exitfuncs()
    finally:
        exit_process(code & 0xFF if code >= 0 else 1)


def _set_command_line(cmdline: list[str]) -> None:
    """Make /proc/self/cmdline read `cmdline`: written over the server's own arguments (the
    kernel reads the memory between arg_start and arg_end), which the launcher made long enough
    (launcher/forkserver.ROOM); a command longer than that is cut, NUL-terminated."""
    fields = open("/proc/self/stat").read().rsplit(")", 1)[1].split()
    start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end: fields 48 and 49 of proc(5)
    text = "\0".join(cmdline).encode()[: end - start - 1]
    ctypes.memmove(start, text + b"\0" * (end - start - len(text)), end - start)


def _without_room(cmdline: str) -> list[str]:
    """This process's command line without the padding: what `ps` shows of the server."""
    args = cmdline.rstrip("\0").split("\0")
    at = args.index("--room")
    return args[:at] + args[at + 2:]


def _send(sock: socket.socket, message: dict) -> None:
    try:
        sock.sendall(json.dumps(message).encode())  # one message: the socket keeps its bounds
    except OSError:
        pass  # the launcher has gone: nobody to tell


if __name__ == "__main__":
    main()
