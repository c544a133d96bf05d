"""The apt Jazzy path: both packages build with colcon (from PyPI) in a fresh workspace, and a
lockstep run goes through the installed entry points only, never the source tree."""
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import CONFIG, ROOT
from ros_helpers import bag_metadata
from ppc_formation_ros.launcher import forkserver

pytestmark = [pytest.mark.ros, pytest.mark.slow]

# the processes of a recorded run (markers: in the recorder's), and the fork server they come from
# (where Linux has pidfd_open: launcher/forkserver.supported)
NODES = ("agent", "world", "leader", "recorder") + (("forkserver",) if forkserver.supported() else ())
ENTRY_POINTS = ("agent", "world", "leader", "recorder", "forkserver", "markers", "player", "foxglove_bridge",
                "container", "run_formation", "teleop")


def _clean_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH")}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"  # colcon, from the venv
    return env


def _watch_processes(marker: str, seen: set, stop: threading.Event) -> None:
    """Collect the command lines of every process whose command line mentions `marker`."""
    while not stop.is_set():
        out = subprocess.run(["ps", "-eww", "-o", "args="], capture_output=True, text=True).stdout
        seen.update(line.strip() for line in out.splitlines() if marker in line)
        time.sleep(0.1)


def test_colcon_workspace_runs_through_installed_entry_points(tmp_path):
    ws = tmp_path / "ws"
    for pkg in ("ppc_formation_msgs_py", "ppc_formation_ros"):
        shutil.copytree(ROOT / pkg, ws / "src" / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    env = _clean_env()
    t0 = time.monotonic()
    build = subprocess.run(["colcon", "build", "--base-paths", "src"], cwd=ws, env=env, capture_output=True,
                           text=True, timeout=180)
    assert build.returncode == 0, build.stdout + build.stderr
    print(f"colcon build: {time.monotonic() - t0:.1f} s")
    lib = ws / "install" / "ppc_formation_ros" / "lib" / "ppc_formation_ros"
    assert sorted(p.name for p in lib.iterdir()) == sorted(ENTRY_POINTS)

    out = tmp_path / "run"
    script = (f"source {ws}/install/setup.bash && cd {tmp_path} && "
              f"python -c 'import ppc_formation_ros, ppc_formation_msgs_py; "
              f"print(ppc_formation_ros.__file__); print(ppc_formation_msgs_py.__file__)' && "
              f"{lib}/run_formation {CONFIG / 'maneuver.yaml'} --duration 0.2 --out {out} --no-plots && "
              f"{lib}/player {out} --rate 20 --topics /world/poses")
    seen: set = set()
    stop = threading.Event()
    watcher = threading.Thread(target=_watch_processes, args=(str(lib), seen, stop))
    watcher.start()
    try:
        run = subprocess.run(["bash", "-c", script], env=env, capture_output=True, text=True, timeout=120)
    finally:
        stop.set()
        watcher.join()
    text = run.stdout + run.stderr
    assert run.returncode == 0, text
    lines = run.stdout.splitlines()
    install = str(ws / "install")
    assert lines[0].startswith(install) and lines[1].startswith(install), lines[:2]  # not the source tree
    # the launcher started every node through its installed console script
    # (a console script's command line is `<venv python> <lib>/<name> --ros-args ...`)
    started = {Path(arg).name for cmd in seen for arg in cmd.split()[:2] if arg.startswith(str(lib))}
    assert set(NODES) <= started, (started, sorted(seen))
    assert not [cmd for cmd in seen if " -m ppc_formation_ros" in cmd], sorted(seen)
    assert [cmd for cmd in seen if f"{lib}/recorder --markers --ros-args" in cmd], sorted(seen)
    _, counts = bag_metadata(out / "bag")
    assert counts["/world/poses"] == 201 and counts["/formation/markers"] >= 4, counts
    assert "replayed 201 messages on 1 topics" in run.stdout, text
