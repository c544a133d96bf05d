"""A run on one machine talks UDP on 127.0.0.1 only, never Fast DDS's shared memory (in which
one killed reader stalls the others: docs/reliability.md). Checked on the live processes."""
import re
import subprocess
from pathlib import Path

import pytest

from conftest import CONFIG
from ppc_formation_ros.core.scenario import load_scenario
from ros_helpers import run_in_thread, run_processes, started_at, wait_for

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
    pids = list(run_processes(out))
    maps = {p: Path(f"/proc/{p}/maps").read_text() for p in pids}
    sockets = subprocess.run(["ss", "-uanp"], capture_output=True, text=True).stdout
    t.join(timeout=180)
    assert box["r"].exit_code == 0, box["r"].messages
    assert (discovery == "server") == any("Discovery Server on 127.0.0.1" in m for m in box["r"].messages)
    assert len(pids) >= 6, pids  # the world and five agents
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
