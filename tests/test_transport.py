"""A run on one machine talks UDP on 127.0.0.1 only, never Fast DDS's shared memory (in which
one killed reader stalls the others: docs/reliability.md). Checked on the live processes."""
import re
import subprocess
import threading
import time
from pathlib import Path

import pytest

from conftest import CONFIG
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.launcher import run_formation

pytestmark = pytest.mark.ros


def _run_pids(out: Path) -> list[int]:
    key = str(out / "params.yaml").encode()
    pids = []
    for pid in Path("/proc").iterdir():
        if pid.name.isdigit():
            try:
                if key in (pid / "cmdline").read_bytes():
                    pids.append(int(pid.name))
            except OSError:
                continue
    return pids


def test_every_process_of_a_run_uses_loopback_udp_and_no_shared_memory(tmp_path):
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=4.0)
    out = tmp_path / "run"
    box = {}
    t = threading.Thread(target=lambda: box.setdefault("r", run_formation(sc, "lockstep", out, plots=False,
                                                                          report=lambda m: None)))
    t.start()
    deadline = time.monotonic() + 120
    log = out / "logs" / "world.log"
    while not (log.exists() and "all endpoints matched" in log.read_text(errors="replace")):
        assert time.monotonic() < deadline and t.is_alive(), "the run did not start"
        time.sleep(0.05)
    pids = _run_pids(out)
    maps = {p: Path(f"/proc/{p}/maps").read_text() for p in pids}
    sockets = subprocess.run(["ss", "-uanp"], capture_output=True, text=True).stdout
    t.join(timeout=180)
    assert box["r"].exit_code == 0, box["r"].messages
    assert len(pids) >= 6, pids  # the world and five agents
    assert not [p for p, m in maps.items() if "/dev/shm/fastrtps_" in m], "a process mapped Fast DDS shared memory"
    bound = set()
    for line in sockets.splitlines():
        pid = re.search(r"pid=(\d+)", line)
        if pid and int(pid.group(1)) in pids:
            bound.add(line.split()[3].rsplit(":", 1)[0])
    assert bound and bound <= {"127.0.0.1", "239.255.0.1"}, bound  # nothing on another interface
