"""Real-time scheduling of the control loop (ppc_formation_ros/runtime/scheduling.py, docs/conventions.md
"Scheduling"): SCHED_FIFO for the world, the agents, the leader and the recorder, inherited by
their ROS and Fast DDS threads; refused rights are a reason, never a silent normal priority."""
import os
import subprocess
import sys
import threading

import pytest

from conftest import CONFIG, ROOT
from ppc_formation_ros.runtime import scheduling
from ppc_formation_ros.core.scenario import load_scenario
from ros_helpers import per_thread, run_in_thread, run_processes, started_at, wait_for


def _in_a_thread(fn):
    """fn() on a thread of its own (a thread's policy is its own: the test process stays normal)."""
    box = {}
    t = threading.Thread(target=lambda: box.setdefault("r", fn()))
    t.start()
    t.join()
    return box["r"]


def _allowed(priority: int) -> None:
    why = scheduling.refusal(priority)
    if why is not None:
        pytest.skip(f"this user may not use SCHED_FIFO here: {why}")


def test_the_environment_puts_the_calling_thread_under_sched_fifo():
    _allowed(7)
    line, policy = _in_a_thread(lambda: (scheduling.apply_from_env({scheduling.ENV: "7"}), scheduling.policy_of()))
    assert policy == ("SCHED_FIFO", 7) and "SCHED_FIFO priority 7" in line
    assert scheduling.policy_of() == ("SCHED_OTHER", 0)  # this thread was not touched


@pytest.mark.parametrize("value, said", [("", None), ("0", None), ("abc", "normal scheduling"),
                                         ("150", "normal scheduling")])
def test_no_priority_asked_or_a_bad_one_leaves_normal_scheduling(value, said):
    line, policy = _in_a_thread(lambda: (scheduling.apply_from_env({scheduling.ENV: value}), scheduling.policy_of()))
    assert policy == ("SCHED_OTHER", 0)
    assert line is None if said is None else said in line


def _refusal_as_nobody(priority: int) -> str | None:
    """scheduling.refusal in a forked child that dropped root (as root), else here."""
    if os.geteuid() != 0:
        return scheduling.refusal(priority)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: no rights, then the question; any error is the parent's failure
        status = 1
        try:
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            os.write(w, ("ok:" + (scheduling.refusal(priority) or "")).encode())
            status = 0
        except BaseException:
            import traceback

            os.write(w, ("error:" + traceback.format_exc()).encode())
        finally:
            os._exit(status)
    os.close(w)
    with os.fdopen(r) as fh:
        text = fh.read()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0 and text.startswith("ok:"), text  # not a skip
    return text[len("ok:"):] or None


def test_a_user_without_the_right_gets_the_reason():
    why = _refusal_as_nobody(50)
    if why is None:
        pytest.skip("this user may use SCHED_FIFO 50 (an rtprio limit or CAP_SYS_NICE): no refusal to see")
    assert "SCHED_FIFO 50 refused" in why and "ulimit -r" in why and "CAP_SYS_NICE" in why


def _without_cap_sys_nice() -> list[str]:
    """The command prefix that runs a program as root without CAP_SYS_NICE (as in a container)."""
    import shutil

    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and util-linux's setpriv to take CAP_SYS_NICE away")
    return ["setpriv", "--inh-caps=-sys_nice", "--bounding-set=-sys_nice"]


@pytest.mark.ros
def test_without_the_right_real_time_runs_at_normal_priority_and_says_why_and_asking_exits_2(tmp_path):
    drop = _without_cap_sys_nice()
    cmd = [*drop, sys.executable, str(ROOT / "scripts" / "run_formation.py"), str(CONFIG / "pentagon_realtime.yaml"),
           "--mode", "realtime", "--duration", "1", "--no-record", "--no-plots"]
    p = subprocess.run([*cmd, "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "scheduling: normal, not real-time: SCHED_FIFO 50 refused" in p.stdout, p.stdout
    import json

    assert json.loads((tmp_path / "run" / "summary.json").read_text())["rt_priority"] == 0
    asked = subprocess.run([*cmd, "--rt-priority", "50", "--out", str(tmp_path / "asked")], capture_output=True,
                           text=True, timeout=60)
    lines = asked.stderr.strip().splitlines()
    assert asked.returncode == 2 and len(lines) == 1 and "--rt-priority 50" in lines[0] and "CAP_SYS_NICE" in lines[0]
    assert not (tmp_path / "asked").exists()


def test_the_launchers_choice(monkeypatch):
    assert scheduling.control_priority(None, "lockstep") == (0, None)  # lockstep never waits for a clock
    assert scheduling.control_priority(0, "realtime") == (0, None)
    with pytest.raises(ValueError, match="0 .normal scheduling. or a SCHED_FIFO priority 1..99"):
        scheduling.control_priority(100, "realtime")
    monkeypatch.setattr(scheduling, "refusal", lambda p: f"SCHED_FIFO {p} refused (PermissionError)")
    priority, note = scheduling.control_priority(None, "realtime")  # unasked: normal, and why
    assert priority == 0 and "normal, not real-time" in note and "PermissionError" in note
    with pytest.raises(ValueError, match="--rt-priority 20: SCHED_FIFO 20 refused"):
        scheduling.control_priority(20, "lockstep")  # asked for: refused is an error
    monkeypatch.setattr(scheduling, "refusal", lambda p: None)
    assert scheduling.control_priority(None, "realtime")[0] == scheduling.DEFAULT_PRIORITY
    assert scheduling.control_priority(20, "lockstep")[0] == 20


def test_a_priority_out_of_range_exits_2_with_one_line_and_writes_nothing(tmp_path):
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_formation.py"), str(CONFIG / "pentagon.yaml"),
                        "--rt-priority", "100", "--out", str(tmp_path / "o")], capture_output=True, text=True,
                       timeout=60)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "--rt-priority" in lines[0], p.stderr
    assert not (tmp_path / "o").exists()


def _threads(pid: int) -> dict:
    """{thread name: set of (policy, priority)} of a live process."""
    return {name: set(policies) for name, policies in
            per_thread(pid, lambda task: scheduling.policy_of(int(task.name))).items()}


@pytest.mark.ros
def test_a_real_time_run_puts_its_control_loop_and_every_dds_thread_under_sched_fifo(tmp_path):
    _allowed(scheduling.DEFAULT_PRIORITY)
    sc = load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(method="sampled", duration=3.0)
    out = tmp_path / "run"
    t, box = run_in_thread(sc=sc, mode="realtime", out=out, plots=False, record=True)
    wait_for(lambda: started_at(out) is not None or not t.is_alive(), 120, "the run's first step")
    assert t.is_alive(), "the run ended before its first step"
    seen = {}
    for pid, cmd in run_processes(out).items():
        module = next((c.decode().rsplit(".", 1)[1] for c in cmd if c.startswith(b"ppc_formation_ros.nodes.")), None)
        seen.setdefault(module, []).append(_threads(pid))
    t.join(timeout=120)
    res = box["r"]
    assert res.exit_code == 0, res.messages
    fifo = ("SCHED_FIFO", scheduling.DEFAULT_PRIORITY)
    assert len(seen["agent"]) == 5 and len(seen["world"]) == 1, sorted(seen)
    for threads in seen["agent"] + seen["world"]:
        dds = {name: pol for name, pol in threads.items() if name.startswith("dds.")}
        assert dds and all(pol == {fifo} for pol in dds.values()), threads  # every Fast DDS thread inherited it
        assert fifo in threads["python"], threads  # the executor's thread
    for threads in seen["recorder"]:  # the recorder too, so that it keeps up with the writers
        assert {fifo} == threads["dds.ev.0"] and fifo in threads["python"], threads
    assert scheduling.policy_of() == ("SCHED_OTHER", 0)  # the launcher's own thread (this test's) stays normal
    assert res.summary["rt_priority"] == scheduling.DEFAULT_PRIORITY
    assert any("scheduling: SCHED_FIFO 50" in m for m in res.messages), res.messages
    assert res.summary["bag_lost_messages"] == {}
    assert "SCHED_FIFO priority 50" in (out / "logs" / "agent_1.log").read_text()
