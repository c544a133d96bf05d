"""The run's fork server (nodes/forkserver.py, launcher/forkserver.py), on real processes: a
forked process is the command it stands for (its command line, arguments, environment,
process group, streams and exit code), signals and restarts reach it as they reach a process
started on its own, it dies with the server, and a run's node processes are all forked from
the run's server."""
import json
import os
import signal
import sys
import textwrap
import time
from pathlib import Path

import pytest

from conftest import CONFIG
from ros_helpers import processes_with, run_in_thread, run_processes
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.launcher import forkserver
from ppc_formation_ros.launcher.processes import fork_server, restart, send, start_process

pytestmark = pytest.mark.skipif(not forkserver.supported(), reason="the fork server needs Linux 5.3's pidfd_open")

# what argv[1] says: "report" its view of itself and exit 3; "raise"; "interrupt"; "wait" forever
CHILD = textwrap.dedent("""
    import json, os, sys, time
    how = sys.argv[1]
    if how == "report":
        print(json.dumps({"argv": sys.argv, "cmdline": open("/proc/self/cmdline", "rb").read().decode(),
                          "marker": os.environ.get("PPC_TEST_MARKER"), "home": os.environ.get("HOME"),
                          "sid": os.getsid(0), "pid": os.getpid(), "ppid": os.getppid(),
                          "stdin": os.readlink("/proc/self/fd/0"), "main": __name__}), flush=True)
        print("to stderr", file=sys.stderr)
        os.write(1, b"a raw write\\n")
        sys.exit(3)
    if how == "raise":
        raise ValueError("boom")
    if how == "interrupt":
        raise KeyboardInterrupt
    print("ready", flush=True)
    while True:
        time.sleep(0.01)
""")


@pytest.fixture
def server(tmp_path):
    with fork_server({"PATH": os.environ.get("PATH", ""), "PYTHONUNBUFFERED": "1"}, tmp_path, str(tmp_path)) as s:
        yield s


def _child(tmp_path, how, name=None, env=None):
    script = tmp_path / "child.py"
    if not script.exists():  # once: rewriting it while a child reads it gave that child an empty script
        script.write_text(CHILD)
    return start_process(name or how, None, [], env or {"PPC_TEST_MARKER": "yes"}, tmp_path, script=script,
                         extra_args=[how])


def _wait(p, timeout=30.0):
    deadline = time.monotonic() + timeout
    while p.returncode is None:
        assert time.monotonic() < deadline, f"{p.name} still running"
        time.sleep(0.02)
    return p.returncode


def _ready(p, timeout=30.0):
    deadline = time.monotonic() + timeout
    while "ready" not in p.log.read_text():
        assert time.monotonic() < deadline, p.log.read_text()
        time.sleep(0.02)


def _find_server(label: Path) -> int:
    found = processes_with(forkserver.MODULE, str(label))
    if not found:
        raise AssertionError(f"no fork server for {label}")
    return next(iter(found))


def test_a_forked_process_is_the_command_it_stands_for(tmp_path, server):
    p = _child(tmp_path, "report")
    assert _wait(p) == 3
    lines = p.log.read_text().splitlines()
    seen = json.loads(lines[0])
    assert seen["cmdline"].rstrip("\0").split("\0") == p.cmd  # what ps and pgrep -f show
    assert p.cmd == [sys.executable, str(tmp_path / "child.py"), "report", "--ros-args"]
    assert seen["argv"] == [str(tmp_path / "child.py"), "report", "--ros-args"]
    assert seen["main"] == "__main__"
    assert seen["marker"] == "yes" and seen["home"] is None  # exactly the environment given
    assert seen["sid"] == seen["pid"] == p.popen.pid  # its own process group (setsid): the launcher signals the group
    assert seen["ppid"] == _find_server(tmp_path)
    assert seen["stdin"] == "/dev/null"
    assert "to stderr" in lines and "a raw write" in lines


@pytest.mark.parametrize("how, code, says", [("raise", 1, "ValueError: boom"),
                                             ("interrupt", -signal.SIGINT, "KeyboardInterrupt")])
def test_a_forked_process_ends_as_the_interpreter_would(tmp_path, server, how, code, says):
    p = _child(tmp_path, how)
    assert _wait(p) == code
    assert "Traceback" in p.log.read_text() and says in p.log.read_text()


def test_a_signal_sent_as_soon_as_it_started_reaches_it(tmp_path, server):
    """start_process returns once the child has called setsid: a SIGKILL to its group at once
    cannot miss it (before the child's setsid the group does not exist)."""
    procs = [_child(tmp_path, "wait", name=f"w{i}") for i in range(5)]
    for p in procs:
        send(p, signal.SIGKILL)
    assert [_wait(p) for p in procs] == [-signal.SIGKILL] * 5


def test_a_restart_forks_the_same_command_again_from_the_server(tmp_path, server):
    p = _child(tmp_path, "wait")
    _ready(p)
    send(p, signal.SIGKILL)
    assert _wait(p) == -signal.SIGKILL
    again = restart(p)
    assert again.popen.pid != p.popen.pid and again.cmd == p.cmd
    _ready(again)
    assert os.getsid(again.popen.pid) == again.popen.pid
    assert "--- restarted after exit code -9 ---" in again.log.read_text()
    send(again, signal.SIGTERM)
    assert _wait(again) == -signal.SIGTERM


def test_the_children_die_with_the_server(tmp_path, server):
    """As a node process dies with the launcher: a run never outlives the process that holds
    its domain."""
    p = _child(tmp_path, "wait")
    _ready(p)
    os.kill(_find_server(tmp_path), signal.SIGKILL)
    assert _wait(p, timeout=10) == -signal.SIGTERM  # the kernel's PR_SET_PDEATHSIG
    stat = Path(f"/proc/{p.popen.pid}/stat")
    assert not stat.exists() or stat.read_text().rsplit(")", 1)[1].split()[0] == "Z"  # gone, or a zombie left to init


def test_every_node_process_of_a_run_is_forked_from_its_server(tmp_path):
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=2.0)
    out = tmp_path / "o"
    thread, box = run_in_thread(sc=sc, mode="lockstep", out=out, plots=False, record=False)
    parents = {}
    deadline = time.monotonic() + 60
    while len(parents) < 6 and time.monotonic() < deadline and thread.is_alive():
        for pid in run_processes(out):
            try:
                parents[pid] = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
        time.sleep(0.05)
    thread.join(timeout=120)
    assert box["r"].exit_code == 0, box["r"].messages
    assert len(parents) == 6, parents  # five agents and the world
    server_pid = set(parents.values())
    assert len(server_pid) == 1 and server_pid != {os.getpid()}, parents


def test_a_run_whose_fork_server_is_killed_fails_and_says_why(tmp_path):
    """SIGKILL to the server mid-run: its children die with it (SIGTERM, so the world still
    writes what it did), and the run fails naming the cause instead of reporting a short run."""
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=60.0)
    out = tmp_path / "o"
    said = []
    thread, box = run_in_thread(sc=sc, mode="lockstep", out=out, plots=False, record=False, report=said.append)
    deadline = time.monotonic() + 60
    log = out / "logs" / "world.log"
    while not (log.exists() and "starting" in log.read_text()) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # stepping
    os.kill(_find_server(out), signal.SIGKILL)
    thread.join(timeout=60)
    assert not thread.is_alive()
    r = box["r"]
    assert r.exit_code == 1, r.messages
    assert any("the fork server exited with code -9 during the run" in m for m in r.messages), r.messages
    assert not run_processes(out)  # nothing of the run is left
    assert not r.summary["complete"]  # what was done is still written
