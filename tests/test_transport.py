"""A run on one machine talks UDP on 127.0.0.1 only, never Fast DDS's shared memory (in which
one killed reader stalls the others: docs/reliability.md), its writers do not wake Fast DDS's
event thread per sample (discovery.NACK_SUPPRESSION_NS), they learn within a second that
their readers hold everything (discovery.loopback_heartbeat_ns), a process that starts late
meets the others at once (discovery.INITIAL_ANNOUNCEMENTS), and an agent waiting at
its end for its readers to leave is woken by their leaving, not a fast poll (agent.END_POLL_S).
Checked on live processes."""
import re
import subprocess
import time
from pathlib import Path

import pytest

from conftest import CONFIG
from ppc_formation_ros.core.scenario import load_scenario
from ros_helpers import per_thread, run_in_thread, run_processes, started_at, wait_for

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("discovery", ["auto", "server"])
def test_every_process_of_a_run_uses_loopback_udp_and_no_shared_memory(tmp_path, discovery):
    """LOCALHOST-style unicast discovery (the default up to 32 processes), and a Discovery Server
    of the run's own (the default past 32; asked for here at n = 5)."""
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=4.0)
    out = tmp_path / "run"
    t, box = run_in_thread(sc=sc, mode="lockstep", out=out, plots=False, discovery_mode=discovery)
    wait_for(lambda: started_at(out) is not None or not t.is_alive(), 120, "the run's first step")
    assert t.is_alive(), "the run ended before its first step"
    processes = run_processes(out)
    pids = list(processes)
    maps = {p: Path(f"/proc/{p}/maps").read_text() for p in pids}
    sockets = subprocess.run(["ss", "-uanp"], capture_output=True, text=True).stdout
    loop = [p for p, cmd in processes.items() if b"ppc_formation_ros.nodes.world" in cmd
            or b"__ns:=/agent_1" in cmd]
    before = {p: _wake_ups(p) for p in loop}
    time.sleep(1.0)
    after = {p: _wake_ups(p) for p in loop}
    t.join(timeout=180)
    assert box["r"].exit_code == 0, box["r"].messages
    assert (discovery == "server") == any("Discovery Server on 127.0.0.1" in m for m in box["r"].messages)
    assert len(pids) >= 6, pids  # the world and five agents
    assert len(loop) == 2, processes
    # discovery.NACK_SUPPRESSION_NS: Fast DDS's event thread is not woken per sample. Per sample,
    # it woke 2.9-3.5 times as often as the executor's thread; with the suppression, 0.15-0.25
    # times (its wake-ups are about constant, the executor's follow the step rate, so on a loaded
    # machine the share rises: the bound is one, not a quarter)
    for p in loop:
        woke = {name: after[p][name] - before[p][name] for name in ("dds.ev.0", "python")}
        assert woke["python"] > 100 and woke["dds.ev.0"] < woke["python"], (processes[p], woke)
    assert not [p for p, m in maps.items() if "/dev/shm/fastrtps_" in m], "a process mapped Fast DDS shared memory"
    bound = set()
    for line in sockets.splitlines():
        pid = re.search(r"pid=(\d+)", line)
        if pid and int(pid.group(1)) in pids:
            bound.add(line.split()[3].rsplit(":", 1)[0])
    assert bound and bound <= {"127.0.0.1", "239.255.0.1"}, bound  # nothing on another interface
    if discovery == "server":  # the run's server listens on 127.0.0.1 alone (it bound 0.0.0.0 before)
        port = re.search(r"UDPv4:\[127\.0\.0\.1\]:(\d+)", (out / "logs" / "discovery_server.log").read_text())[1]
        listening = [line.split()[3] for line in sockets.splitlines() if "fast-discovery" in line
                     and line.split()[3].endswith(f":{port}")]
        assert listening == [f"127.0.0.1:{port}"], listening


def _wake_ups(pid: int) -> dict:
    """{thread name: voluntary context switches (times it slept and was woken)} of a live process;
    threads of one name are summed (rclpy starts more than one "python" thread)."""
    def switches(task):
        return int(re.search(r"^voluntary_ctxt_switches:\s+(\d+)", (task / "status").read_text(), re.M)[1])

    return {name: sum(counts) for name, counts in per_thread(pid, switches).items()}


@pytest.mark.parametrize("discovery,fix", [("localhost", "--discovery server"), ("server", "--agents-per-process K")])
def test_a_start_timeout_names_the_unmatched_endpoints_and_the_fix_for_its_discovery(tmp_path, monkeypatch,
                                                                                   discovery, fix):
    """The world alone (its agents never come): it gives up after its start timeout with the
    endpoints it lacks and the fix for the run's kind of discovery (a Discovery Server run is
    told to group agents, not to start a server it already has)."""
    from ppc_formation_ros.launcher import parameters, run_formation
    from ppc_formation_ros.launcher.environment import unique_domain
    from ppc_formation_ros.launcher.selection import Selection

    monkeypatch.setattr(parameters, "start_timeout", lambda processes: 2.0)
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=0.1)
    world_only = Selection(world=True, leader=False, recorder=False, viewers=False)
    with unique_domain() as domain:  # a partial launch names its domain
        res = run_formation(sc, "lockstep", tmp_path / "run", plots=False, report=lambda m: None,
                            discovery_mode=discovery, nodes=world_only, domain_id=domain, timeout_s=60.0)
    assert res.exit_code == 1
    said = "\n".join(res.messages)
    error = next(line for line in said.splitlines() if "[/world] error:" in line)
    assert "timed out after 2 s waiting for endpoints to match: /agent_1/neighbors," in error, error
    assert "/agent_5/cmd_vel" in error, error
    assert f"Fix: run with {fix}" in error or f"Fix: fewer processes ({fix})" in error, error
    assert ("Discovery Server" in error) == (discovery == "server"), error


# a reliable writer and its reader, each in its own process (in one process Fast DDS delivers
# and acknowledges directly, without heartbeats); `argv[1]` is the role
ACK_PROBE = """
import sys, time
import rclpy
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

rclpy.init()
node = rclpy.create_node("ack_probe_" + sys.argv[1])
qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
if sys.argv[1] == "reader":
    node.create_subscription(String, "ack_probe", lambda m: None, qos)
    end = time.monotonic() + 60
    while time.monotonic() < end and node.count_publishers("ack_probe") == 0:
        rclpy.spin_once(node, timeout_sec=0.05)
    while node.count_publishers("ack_probe") > 0:  # until the writer leaves
        rclpy.spin_once(node, timeout_sec=0.05)
else:
    pub = node.create_publisher(String, "ack_probe", qos)
    while pub.get_subscription_count() == 0:
        time.sleep(0.05)
    time.sleep(0.5)
    waits = []
    for trial in range(5):
        for k in range(60):  # 0.3 s of samples: acknowledged only in answer to a heartbeat
            pub.publish(String(data=str(k)))
            time.sleep(0.005)
        t0 = time.monotonic()
        acked = pub.wait_for_all_acked(Duration(seconds=10))
        waits.append(time.monotonic() - t0 if acked else float("inf"))
    print("waits", " ".join(f"{w:.3f}" for w in waits), flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""


def test_a_writer_on_one_machine_learns_within_a_heartbeat_period_that_its_reader_has_everything(tmp_path):
    """discovery.loopback_heartbeat_ns: every wait for acknowledgements at a run's end lasts
    until the writer's next periodic heartbeat (our Fast DDS, 2.14.5, sends none when asked to
    wait). A run of few agents has the shortest period, 100 ms, so its waits are the shortest."""
    import sys

    from ppc_formation_ros.launcher.discovery import loopback_env, loopback_heartbeat_ns
    from ppc_formation_ros.launcher.environment import isolated_env, unique_domain

    script = tmp_path / "ack_probe.py"
    script.write_text(ACK_PROBE)
    with unique_domain() as domain:
        env = loopback_env(isolated_env(domain), tmp_path / "profiles.xml", agents=0)
        reader = subprocess.Popen([sys.executable, str(script), "reader"], env=env)
        try:
            writer = subprocess.run([sys.executable, str(script), "writer"], env=env, capture_output=True, text=True,
                                    timeout=120)
            reader.wait(timeout=30)  # it ends once the writer has left
        finally:
            reader.kill()
    assert writer.returncode == 0, writer.stderr
    waits = [float(w) for w in writer.stdout.split("waits", 1)[1].split()]
    assert len(waits) == 5 and max(waits) < loopback_heartbeat_ns(0) / 1e9 + 0.25, waits


LATE_PROBE = """
import sys, time
import rclpy
from std_msgs.msg import Empty

rclpy.init()
me, other = sys.argv[1], "b" if sys.argv[1] == "a" else "a"
node = rclpy.create_node("late_probe_" + me)
pub = node.create_publisher(Empty, "late_probe_" + me, 10)
sub = node.create_subscription(Empty, "late_probe_" + other, lambda m: None, 10)
up = time.monotonic()
end = up + float(sys.argv[2])
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.01)
    if sub.get_publisher_count() and pub.get_subscription_count():
        print(f"matched after {time.monotonic() - up:.3f}", flush=True)
        if me == "b":
            break
node.destroy_node()
rclpy.try_shutdown()
"""


def test_a_process_that_starts_two_seconds_after_another_meets_it_at_once(tmp_path):
    """discovery.INITIAL_ANNOUNCEMENTS: a participant does not answer one it has just
    discovered, so a late one hears the early one only at its next announcement. With Fast
    DDS's 5 first announcements in 0.5 s, then one every 3 s, probes 2 s apart match 1.5 s
    after the second is up."""
    import sys

    from ppc_formation_ros.launcher.discovery import loopback_env
    from ppc_formation_ros.launcher.environment import isolated_env, unique_domain

    script = tmp_path / "late_probe.py"
    script.write_text(LATE_PROBE)
    with unique_domain() as domain:
        env = loopback_env(isolated_env(domain), tmp_path / "profiles.xml", agents=5)
        early = subprocess.Popen([sys.executable, str(script), "a", "8"], env=env, stdout=subprocess.PIPE, text=True)
        try:
            time.sleep(2.0)
            late = subprocess.run([sys.executable, str(script), "b", "6"], env=env, capture_output=True, text=True,
                                  timeout=60)
        finally:
            early.kill()
    assert late.returncode == 0, late.stderr
    assert "matched after" in late.stdout, late.stdout + late.stderr
    assert float(late.stdout.split("matched after")[1].split()[0]) < 0.8, late.stdout


# a reader of /agent_1/cmd_vel that stays after the world has gone, until the file argv[1]
# exists; also a reader of what the world waits for from an extra process (tests/probe_node.py)
LINGERING_READER = """
import sys
from pathlib import Path
import rclpy
from geometry_msgs.msg import PoseArray, TwistStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from ppc_formation_msgs_py import qos, topics

rclpy.init(args=sys.argv)
node = rclpy.create_node("lingering_reader")
node.create_subscription(TwistStamped, topics.cmd_vel(1), lambda m: None, qos.CONTROL)
for i in range(1, int(sys.argv[2]) + 1):
    node.create_subscription(PointCloud2, topics.neighbors(i), lambda m: None, qos.CONTROL)
node.create_subscription(PoseArray, topics.WORLD_POSES, lambda m: None, qos.STATE)
node.create_subscription(Clock, topics.CLOCK, lambda m: None, qos.CLOCK)
release = Path(sys.argv[1])
while not release.exists():
    rclpy.spin_once(node, timeout_sec=0.05)
node.destroy_node()
rclpy.try_shutdown()
"""


def test_an_agent_waiting_at_its_end_for_a_reader_to_leave_is_woken_by_its_leaving_not_a_fast_poll(tmp_path):
    """agent.END_POLL_S: an agent that has answered the last step waits until its writers'
    readers have left. It learns of that on their matched events (100 agents polling every
    20 ms would take about one of this machine's two cores from the world's teardown). Here a
    reader of agent 1's commands stays after the world has gone: while it stays, agent 1's
    threads are woken less often than a 20 ms poll alone would wake them, and once it leaves the
    agent ends by itself (exit 0)."""
    from ppc_formation_ros.launcher.processes import start_process

    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=0.3)
    out, release = tmp_path / "run", tmp_path / "release"
    script = tmp_path / "lingering_reader.py"
    script.write_text(LINGERING_READER)

    def reader(env, logs):
        return start_process("lingering_reader", None, [], env, logs, script=script,
                             extra_args=[str(release), str(sc.n)])

    t, box = run_in_thread(sc=sc, mode="lockstep", out=out, plots=False, extra_processes=[reader])
    world_log, agent_log = out / "logs" / "world.log", out / "logs" / "agent_1.log"
    try:
        wait_for(lambda: world_log.exists() and "]: done:" in world_log.read_text() or not t.is_alive(), 120,
                 "the world's end")
        agent = [p for p, cmd in run_processes(out).items() if b"__ns:=/agent_1" in cmd]
        assert t.is_alive() and len(agent) == 1, "agent 1 ended with its command reader still there"
        time.sleep(0.5)  # the world's teardown
        before, t0 = _wake_ups(agent[0]), time.monotonic()
        time.sleep(2.0)
        after, dt = _wake_ups(agent[0]), time.monotonic() - t0
        woke = {name: (after[name] - before.get(name, 0)) / dt for name in after}
        assert "]: done:" not in agent_log.read_text(), "agent 1 did not wait for its command reader"
    finally:
        release.touch()
        t.join(timeout=120)
    assert box["r"].exit_code == 0, box["r"].messages
    assert "done: answered the last step" in agent_log.read_text()
    # here 60 a second, against 289 with the 20 ms poll (rclpy's "python" threads: the executor's, its timers')
    assert woke["python"] < 120, f"agent 1's threads were woken so often a second while it waited: {woke}"
