"""Scale: generated 3D formations of 50 and 100 agents through the real system, with
no discovery flag (past 32 processes the launcher starts a Discovery Server of its own)."""
from pathlib import Path

import numpy as np
import pytest

from ppc_formation_ros.core.generate import GeneratorOptions, generate
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.launcher import run_formation
from ppc_formation_ros.launcher.parameters import clock_steps
from ppc_formation_ros.launcher.results import REPORT_EDGES
from ros_helpers import bag_metadata

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _scenario(tmp_path: Path, n: int, duration: float, frame_seed: int | None = 1):
    text, _, _ = generate(n, 3, seed=1, opt=GeneratorOptions(duration=1.0))
    path = tmp_path / f"generated_{n}.yaml"
    path.write_text(text)
    return load_scenario(path).with_overrides(duration=duration, frame_seed=frame_seed)


@pytest.fixture(scope="module")
def fifty(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fifty")
    sc = _scenario(tmp, 50, 0.3)
    said = []
    res = run_formation(sc, "lockstep", tmp / "one", plots=False, report=said.append)
    assert res.exit_code == 0, res.messages
    return sc, tmp, said


def test_fifty_agents_one_process_each_equal_the_offline_oracle(fifty):
    sc, tmp, said = fifty
    assert any("Discovery Server" in m for m in said), "51 processes must not rely on LOCALHOST discovery"
    assert (tmp / "one" / "logs" / "discovery_server.log").exists()
    # the printed feasibility table stops at REPORT_EDGES rows; DIR/feasibility.txt has all 144
    whole = (tmp / "one" / "feasibility.txt").read_text().splitlines()
    assert len([line for line in whole if line.startswith("  (")]) == len(sc.formation.edges) == 144
    printed = [m for m in said if m.startswith("  (")]
    assert len(printed) == REPORT_EDGES and all(m in whole for m in printed)
    assert any(m.startswith(f"  ... and {144 - REPORT_EDGES} more edges") and str(tmp / "one" / "feasibility.txt") in m
               for m in said)
    q = np.load(tmp / "one" / "trajectory.npz")["q"]
    assert q.shape == (sc.steps + 1, 50, 3)
    assert np.max(np.abs(q - simulate(sc).q)) < 1e-9


def test_fifty_agents_ten_per_process_give_the_identical_trajectory(fifty):
    sc, tmp, _ = fifty
    res = run_formation(sc, "lockstep", tmp / "grouped", plots=False, report=lambda m: None, agents_per_process=10)
    assert res.exit_code == 0, res.messages
    a = np.load(tmp / "one" / "trajectory.npz")["q"]
    b = np.load(tmp / "grouped" / "trajectory.npz")["q"]
    np.testing.assert_array_equal(a, b)


def test_a_hundred_agents_complete_with_recording_and_exact_bag_counts(tmp_path):
    sc = _scenario(tmp_path, 100, 0.1)
    res = run_formation(sc, "lockstep", tmp_path / "run", plots=False, report=lambda m: None, record=True,
                        agents_per_process=10)
    assert res.exit_code == 0, res.messages
    _, got = bag_metadata(tmp_path / "run" / "bag")
    for i in range(1, sc.n + 1):
        for topic in ("neighbors", "cmd_vel", "edges"):
            assert got[f"/agent_{i}/{topic}"] == sc.steps, (i, topic)
    assert got["/world/poses"] == sc.steps + 1 and got["/clock"] == len(clock_steps(sc.steps, sc.rate_hz))


CHILD = "import sys, rclpy; rclpy.init(); node = rclpy.create_node(sys.argv[1]); print('up', flush=True); sys.stdin.read()"


def _udp_ports_of(pid: int) -> set[int]:
    """The local UDP ports of a process's sockets on 127.0.0.1 (/proc, no tools needed)."""
    import os

    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        cols = line.split()
        if cols[9] in inodes and cols[1].startswith("0100007F:"):
            ports.add(int(cols[1].split(":")[1], 16))
    return ports


def _metatraffic_ids(pid: int, domain: int) -> list[int]:
    """The participant ids of the domain whose metatraffic unicast port a process holds."""
    from ppc_formation_ros.launcher import discovery

    ports = _udp_ports_of(pid)
    return [k for k in range(discovery.MAX_PROCESSES_PER_DOMAIN) if discovery.metatraffic_port(domain, k) in ports]


@pytest.mark.skipif(not Path("/proc/net/udp").exists(), reason="needs Linux's /proc/net/udp")
@pytest.mark.parametrize("profile", ["the run's", "Fast DDS's default"])
def test_a_process_finds_its_discovery_port_past_a_hundred_taken_ones(tmp_path, profile):
    """A participant takes the first free participant id's ports, trying at most
    `mutation_tries` ids (100 by Fast DDS's default). Of 105 bare rclpy processes on one domain,
    4 had no metatraffic unicast port, deaf to discovery: why a recorded n = 100 run with one
    process per agent (102 processes) never started. Here the ports of ids 0-100 are taken by
    plain sockets, as 101 processes would: with the run's profile (launcher/discovery.py) the
    process gets id 101, with the default none."""
    import socket
    import subprocess
    import sys

    from ppc_formation_ros.launcher import discovery
    from ppc_formation_ros.launcher.environment import isolated_env, unique_domain

    taken = 101
    with unique_domain() as domain:
        env = discovery.loopback_env(isolated_env(domain), tmp_path / "profiles.xml", agents=taken - 1, server=True)
        if profile != "the run's":
            xml = tmp_path / "profiles.xml"
            xml.write_text(xml.read_text().replace(f"<mutation_tries>{discovery.MUTATION_TRIES}</mutation_tries>", ""))
        server = discovery.DiscoveryServer(tmp_path / "server.log")
        socks = []
        try:
            for k in range(taken):
                meta = discovery.metatraffic_port(domain, k)
                for port in (meta, meta + 1):  # metatraffic and user unicast of id k
                    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    s.bind(("127.0.0.1", port))
                    socks.append(s)
            child = subprocess.Popen([sys.executable, "-c", CHILD, "late"], env=server.client_env(env), text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
            try:
                assert child.stdout.readline().strip() == "up"
                ids = _metatraffic_ids(child.pid, domain)
            finally:
                child.kill()
                child.wait()
        finally:
            for s in socks:
                s.close()
            server.stop()
    assert ids == ([taken] if profile == "the run's" else []), ids


def test_more_processes_than_a_domain_holds_is_refused_before_anything_starts(tmp_path):
    """150 agents, one process each, and the world: more than the 120 participants one domain
    holds on a host (discovery.MAX_PROCESSES_PER_DOMAIN), or the 101 of a network run. The
    launcher says so and how many to group, before starting anything (the CLI exits 2 with the
    line)."""
    from ppc_formation_ros.launcher import discovery

    sc = _scenario(tmp_path, 150, 0.05)
    # a previous run's files in DIR: a refused command line leaves them as they were (the kept
    # funnel states, the drop counts and world.npz)
    previous = [tmp_path / "run" / "state" / "agent_1.json", tmp_path / "run" / "logs" / "stats" / "world.json",
                tmp_path / "run" / "world.npz"]
    for path in previous:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("kept")
    with pytest.raises(ValueError, match=r"151 ROS processes on this machine: one ROS domain holds at most 120 "
                                         r"here .*discovery server.*--agents-per-process 2 or more"):
        run_formation(sc, "lockstep", tmp_path / "run", plots=False, report=lambda m: None)
    assert [path.read_text() for path in previous] == ["kept"] * 3
    assert sorted(p.name for p in (tmp_path / "run" / "logs").iterdir()) == ["stats"]  # nothing started
    assert discovery.max_processes("server") == discovery.MUTATION_TRIES + 1 == 120
    # a network run keeps Fast DDS's default tries: 101 participants
    with pytest.raises(ValueError, match=r"151 ROS processes .* at most 101 here \(Fast DDS's ports, discovery subnet"):
        run_formation(sc, "lockstep", tmp_path / "run", plots=False, report=lambda m: None, discovery_mode="subnet")
