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

from ..scheduling import ENV as RT_PRIORITY_ENV

LOCK_DIR = Path(tempfile.gettempdir()) / "ppc_formation_domains"
DOMAIN_IDS = range(1, 101)  # 0 is everyone's default; ids above ~101 collide with ephemeral ports


@contextlib.contextmanager
def unique_domain():
    """Yield a ROS_DOMAIN_ID no other run on this machine holds, for the duration of the block."""
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    ids = list(DOMAIN_IDS)
    random.SystemRandom().shuffle(ids)
    for domain in ids:
        fh = open(LOCK_DIR / f"{domain}.lock", "w")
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
    env.pop(RT_PRIORITY_ENV, None)  # the launcher gives it to the control loop's processes only (scheduling.py)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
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
