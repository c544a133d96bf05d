"""Helpers for tests that run the real multi-process ROS system."""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from conftest import CONFIG
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.launcher import run_formation


@functools.lru_cache(maxsize=None)
def _cached(config: str, mode: str, overrides: tuple, out: str):
    kw = dict(overrides)
    if "controller" in kw:
        kw["law"] = kw.pop("controller")
    sc = load_scenario(CONFIG / config).with_overrides(method="sampled", **kw)
    res = run_formation(sc, mode, Path(out), plots=False)
    assert res.exit_code == 0, "\n".join(res.messages)
    z = np.load(Path(out) / "trajectory.npz")
    return sc, res.summary, {k: z[k] for k in z.files}


def ros_run(tmp_root: Path, config: str, mode: str = "lockstep", **overrides):
    """Run (once per session for the same arguments) and return (scenario, summary, npz arrays)."""
    key = tuple(sorted(overrides.items()))
    name = f"{Path(config).stem}_{mode}_" + "_".join(f"{k}{v}" for k, v in key)
    return _cached(config, mode, key, str(tmp_root / name))
