"""The launcher's stop of a run's processes (launcher/processes.stop_all), on real processes:
SIGINT, and SIGTERM only for a process that stopped making progress."""
import sys
import textwrap
import time

import pytest

from ppc_formation_ros.launcher import processes
from ppc_formation_ros.launcher.processes import start_command, stop_all

# on SIGINT: sleep `delay` s (closing, as a node does), then exit 0; "never" ignores SIGINT
CHILD = textwrap.dedent("""
    import signal, sys, time
    delay = sys.argv[1]
    def on_int(*_):
        if delay == "never":
            return
        time.sleep(float(delay))
        sys.exit(0)
    signal.signal(signal.SIGINT, on_int)
    print("ready", flush=True)
    while True:
        time.sleep(0.01)
""")


def _start(tmp_path, delays):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    procs = [start_command(f"p{i}", [sys.executable, str(script), d], {}, tmp_path / f"p{i}.log")
             for i, d in enumerate(delays)]
    for p in procs:  # each has its handler before we signal it
        for _ in range(500):
            if "ready" in p.log.read_text():
                break
            time.sleep(0.01)
    return procs


@pytest.fixture
def short_grace(monkeypatch):
    monkeypatch.setattr(processes, "SIGINT_GRACE_S", 1.0)
    monkeypatch.setattr(processes, "SIGTERM_GRACE_S", 1.0)


def test_processes_that_close_one_after_another_are_not_escalated(tmp_path, short_grace):
    """Each ends 0.6 s after the one before (1.8 s in all, past the 1 s grace): as 100 agents
    closing on 2 cores did, where a fixed grace sent SIGTERM and then SIGKILL to all of them."""
    procs = _start(tmp_path, ["0.6", "1.2", "1.8"])
    said = []
    stop_all(procs, said.append)
    assert said == []
    assert [p.returncode for p in procs] == [0, 0, 0]
    assert all(p.killed_with is None for p in procs)


def test_a_process_that_ignores_sigint_gets_sigterm_one_grace_after_the_last_one_ended(tmp_path, short_grace):
    procs = _start(tmp_path, ["0.6", "never"])
    said = []
    t0 = time.monotonic()
    stop_all(procs, said.append)
    waited = time.monotonic() - t0
    assert said == ["had to send SIGTERM to: p1"]
    assert procs[0].returncode == 0 and procs[1].returncode == -15
    assert 1.5 < waited < 5.0, waited  # 0.6 s + the 1 s grace, not the 60 s cap
