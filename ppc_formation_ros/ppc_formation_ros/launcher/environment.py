"""Isolating ROS runs: a unique ROS_DOMAIN_ID per run, and discovery limited to this machine
(or, past what LOCALHOST holds, to a Discovery Server of the run's own: discovery.py).

A domain id is held by an exclusive lock on a file under the system's temp directory for as
long as the run lasts, so two runs or tests on one machine never share a domain. Nothing here
imports rclpy: the environment must be set before a process starts ROS.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import random
import tempfile
from pathlib import Path

from ..runtime.scheduling import ENV as RT_PRIORITY_ENV

LOCK_DIR = Path(tempfile.gettempdir()) / "ppc_formation_domains"
DOMAIN_IDS = range(1, 101)  # 0 is everyone's default; ids above ~101 collide with ephemeral ports


@contextlib.contextmanager
def unique_domain():
    """Yield a ROS_DOMAIN_ID no other run on this machine holds, for the duration of the block.
    The lock directory is shared by every user of the machine, as /tmp is (sticky, writable by
    all), and a lock file another user created is locked through a read-only descriptor."""
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    st = LOCK_DIR.stat()
    if st.st_uid == os.getuid() and st.st_mode & 0o7777 != 0o1777:
        with contextlib.suppress(OSError):
            os.chmod(LOCK_DIR, 0o1777)
    ids = list(DOMAIN_IDS)
    random.SystemRandom().shuffle(ids)
    for domain in ids:
        path = LOCK_DIR / f"{domain}.lock"
        try:
            fh = open(os.open(path, os.O_RDWR | os.O_CREAT, 0o666), "r+")
        except PermissionError:
            try:
                fh = open(path)
            except OSError:
                continue
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        try:
            yield domain
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
            fh.close()
        return
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1}")


def isolated_env(domain: int, base: dict | None = None) -> dict:
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated on Jazzy, and it would override the range
    env.pop("ROS_STATIC_PEERS", None)
    env.pop("ROS_DISCOVERY_SERVER", None)  # only a run's own server (discovery.py), never an inherited one
    env.pop("ROS_SUPER_CLIENT", None)
    env.pop(RT_PRIORITY_ENV, None)  # the launcher gives it to the control loop's processes only (runtime/scheduling.py)
    # always Fast DDS: the isolation (its XML profiles, its Discovery Server, LOCALHOST's 32
    # participants) is Fast DDS's; an inherited rmw_cyclonedds_cpp would discover on the LAN
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    env["PYTHONUNBUFFERED"] = "1"
    return env


@contextlib.contextmanager
def isolated_process_env():
    """Set this process's own environment to a fresh isolated domain (for tests that use rclpy
    in-process), and restore it afterwards."""
    with unique_domain() as domain:
        old = dict(os.environ)
        os.environ.clear()
        os.environ.update(isolated_env(domain, old))
        try:
            yield domain
        finally:
            os.environ.clear()
            os.environ.update(old)
