"""Across machines: the system over emulated hosts (network namespaces joined by a
bridge), DDS over real UDP, with real packet loss from nftables. Needs root, `ip` and `nft`;
elsewhere these tests skip with what is missing."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import CONFIG, ROOT
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.launcher import run_formation
from ppc_formation_ros.launcher.hosts import our_namespaces, missing_requirements
from ros_helpers import bag_counts, expected_counts

pytestmark = [pytest.mark.ros, pytest.mark.slow]
MISSING = missing_requirements(loss_pct=1.0)
needs_hosts = pytest.mark.skipif(MISSING is not None, reason=str(MISSING))
# the tests that drop no packet need no `nft` (one brings a fake of its own)
MISSING_LOSSLESS = missing_requirements(loss_pct=0.0)
needs_lossless_hosts = pytest.mark.skipif(MISSING_LOSSLESS is not None, reason=str(MISSING_LOSSLESS))


def _processes_mentioning(text: str) -> list[str]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if text in cmd:
                out.append(cmd[:120])
    return out


def _assert_nothing_left(out: Path, pid: int = os.getpid()):
    """No namespace (hence no veth link or nftables rule: they live in them) of a launcher of
    this test, and no process of the run."""
    assert [ns for ns in our_namespaces() if ns.startswith(f"ppc{pid}x")] == []
    assert _processes_mentioning(str(out)) == []


@needs_hosts
def test_lockstep_over_three_lossy_hosts_equals_the_offline_oracle_and_records_every_message(tmp_path):
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", rate_hz=200.0, duration=1.5,
                                                                frame_seed=11)
    out = tmp_path / "run"
    said = []
    res = run_formation(sc, "lockstep", out, plots=False, record=True, hosts=3, loss_pct=5.0, report=said.append)
    assert res.exit_code == 0, "\n".join(said)
    z = np.load(out / "trajectory.npz")
    offline = simulate(sc)
    err = np.max(np.abs(z["q"] - offline.q))
    assert err <= 1e-9, err
    s = res.summary
    assert s["hosts"] == 3 and s["loss_pct"] == 5.0 and s["complete"]
    sent = sum(h["udp_packets"] for h in s["network"])
    assert s["udp_packets_dropped"] > 0 and 0.02 < s["udp_packets_dropped"] / sent < 0.08, s["network"]
    assert all(h["tx_packets"] > 100 for h in s["network"])  # every host talked over its link
    counts = bag_counts(out / "bag")
    for topic, n in expected_counts(sc.n, sc.steps, sc.rate_hz).items():
        assert counts[topic] == n, (topic, counts[topic], n)
    agents_logs = sorted((out / "hosts").glob("h*/logs/agent_*.log"))
    assert len(agents_logs) == sc.n  # the agents really ran on hosts 1 and 2
    _assert_nothing_left(out)


@needs_hosts
def test_ctrl_c_during_a_hosts_run_removes_every_namespace_and_process(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "run_formation.py"), str(CONFIG / "pentagon.yaml"),
                          "--mode", "realtime", "--rate", "100", "--duration", "30", "--no-record", "--no-plots",
                          "--hosts", "3", "--loss-pct", "2", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not any(ns.startswith(f"ppc{p.pid}x") for ns in our_namespaces()):
        time.sleep(0.1)
    assert any(ns.startswith(f"ppc{p.pid}x") for ns in our_namespaces()), "the hosts never appeared"
    # a process running in every host's namespace (the world's and the agents'; the bridge's runs none)
    wait_for_processes = time.monotonic() + 60
    while time.monotonic() < wait_for_processes and not _every_host_runs(p.pid):
        time.sleep(0.1)
    assert _every_host_runs(p.pid), "a host never ran its processes"
    os.killpg(p.pid, signal.SIGINT)
    text, _ = p.communicate(timeout=60)
    assert p.returncode == 130, text
    _assert_nothing_left(out, p.pid)


def _every_host_runs(launcher_pid: int) -> bool:
    """Whether a node process (not only its host's launcher) runs in every host's namespace."""
    hosts = [ns for ns in our_namespaces() if ns.startswith(f"ppc{launcher_pid}x") and not ns.endswith("br")]

    def runs_a_node(ns: str) -> bool:
        for pid in subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split():
            try:
                if b"ppc_formation_ros.nodes." in Path(f"/proc/{pid}/cmdline").read_bytes():
                    return True
            except OSError:
                continue
        return False

    return bool(hosts) and all(runs_a_node(ns) for ns in hosts)


def test_hosts_without_what_they_need_exit_2_with_one_line(tmp_path):
    env = dict(os.environ, PATH="/nonexistent")  # no `ip`, no `nft`
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_formation.py"), str(CONFIG / "pentagon.yaml"),
                        "--duration", "0.1", "--hosts", "2", "--loss-pct", "1", "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "--hosts needs" in lines[0] and "Traceback" not in p.stderr, p.stderr
    assert not (tmp_path / "run" / "summary.json").exists()


@needs_lossless_hosts
def test_a_kernel_that_refuses_the_loss_rule_is_one_line_and_exit_2_and_leaves_nothing(tmp_path):
    """A kernel without nf_tables (a container's) fails `nft add table`, which `which nft` cannot
    foresee: an `nft` that fails so is put first on PATH. The failure is one line, exit 2, and
    every namespace made before is removed."""
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "nft").write_text("#!/bin/sh\necho 'Error: Could not process rule: Operation not supported' >&2\nexit 1\n")
    (fake / "nft").chmod(0o755)
    env = dict(os.environ, PATH=f"{fake}:{os.environ['PATH']}")
    p = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "run_formation.py"), str(CONFIG / "pentagon.yaml"),
                          "--duration", "0.1", "--hosts", "2", "--loss-pct", "1", "--out", str(tmp_path / "run")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2, err
    lines = [line for line in err.strip().splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "could not build its emulated network" in lines[0], err
    assert "Operation not supported" in lines[0] and "Traceback" not in err, err
    _assert_nothing_left(tmp_path / "run", p.pid)


@needs_hosts
@pytest.mark.flaky(reruns=1)
def test_realtime_over_a_wifi_like_link_reaches_the_right_shape_as_predicted(tmp_path):
    """100 Hz over 3 hosts, 5 +- 1 ms of modelled delay each way and 2 % real loss: the aware
    law with its declared 20 ms bound holds its funnel and reaches the target shape, as the
    analysis predicted before the run."""
    from ppc_formation_ros.core.feasibility import analyze

    sc = load_scenario(CONFIG / "pentagon_wifi.yaml")
    assert (sc.channel.delay_s, sc.channel.jitter_s, sc.rate_hz) == (0.005, 0.001, 100.0)
    rep = analyze(sc, mode="realtime", loss_pct=2.0)
    assert rep.verdict in ("feasible", "marginal") and rep.stable, rep.lines()
    said = []
    res = run_formation(sc, "realtime", tmp_path / "run", plots=False, hosts=3, loss_pct=2.0, report=said.append)
    assert res.exit_code == 0, "\n".join(said)
    s = res.summary
    assert s["final_shape_error"] < 0.02, s
    assert s["funnel_exit_events"] == 0 and s["min_funnel_margin"] > 0, s  # as predicted
    assert 0 < s["latency_p50_ms"] <= s["latency_p99_ms"]
    assert s["latency_p50_ms"] > 5.0  # the measurement's modelled delay is part of it
    assert s["udp_packets_dropped"] > 0 and s["channel_delay_ms"] == 5.0
    _assert_nothing_left(tmp_path / "run")


@needs_lossless_hosts
def test_a_hosts_run_that_fails_removes_every_namespace_and_process(tmp_path):
    """A run whose hosts cannot finish (6 000 lockstep steps under a 1 s limit) exits 1, and
    leaves nothing behind."""
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", rate_hz=100.0, duration=60.0)
    said = []
    res = run_formation(sc, "lockstep", tmp_path / "run", plots=False, hosts=2, timeout_s=1.0, report=said.append)
    assert res.exit_code == 1, "\n".join(said)
    assert any("failed with exit code" in m or "did not finish" in m for m in said), said
    _assert_nothing_left(tmp_path / "run")
