"""Re-run chosen rows of a Monte Carlo study through the real ROS 2 system in lockstep, and check
that each row's class, from the world's trajectory, is the offline one.

A row's start and robustness constants go into a scenario YAML of its own in the run directory
(the world reads its scenario from a file); its law, disturbance, rate and horizon are the
launcher's overrides. Each re-run is one `launcher.run_formation` in lockstep, classified by
`core.study.classify`, and compared with the offline simulation of the same scenario.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from ..core import study
from ..core.errors import ScenarioError
from ..core.scenario import load_scenario
from ..core.simulate import simulate
from .runner import load_config, row_key, spec_of

ROS_LOG = "ros_rerun.jsonl"


def row_yaml(text: str, sc) -> str:
    """The scenario YAML text with sc's initial positions and robustness constants."""
    data = yaml.safe_load(text)
    for agent, q in zip(data["agents"], sc.q0):
        agent["initial"] = [float(x) for x in q]
    p = sc.performance
    data["performance"].update(mu=p.mu, mu_upper=p.mu_upper, mu_lower=p.mu_lower)
    return yaml.safe_dump(data, sort_keys=False)


def row_scenario(row: dict, run_dir: Path):
    """(the offline scenario of a row, the same scenario loaded from its own YAML in run_dir)."""
    cfg = load_config(row["formation"])
    if cfg.digest != row["digest"]:
        raise ScenarioError(row["formation"], "changed since the row was made: it cannot be re-run")
    offline = study.scenario_for(cfg.scenario, spec_of(row))
    if study.refused_start(offline) is not None:
        raise ScenarioError(f"row {row['scale']}/{row['draw']}", "Algorithm 1 refuses its start: no run to repeat")
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "scenario.yaml"
    path.write_text(row_yaml(cfg.text, offline))
    live = load_scenario(path).with_overrides(law=offline.law, disturbance_scale=offline.disturbance_scale,
                                              method="sampled", rate_hz=offline.rate_hz, duration=offline.duration)
    return offline, live


def rerun(row: dict, run_dir: Path, report=print) -> dict:
    """Re-run one row through ROS in lockstep; its record (the classes, the trajectory difference)."""
    from ..launcher import run_formation

    offline, live = row_scenario(row, Path(run_dir))
    t0 = time.monotonic()
    res = run_formation(live, "lockstep", Path(run_dir), report=lambda m: None, plots=False, record=False)
    wall = time.monotonic() - t0
    if res.exit_code != 0:
        raise RuntimeError(f"the ROS run of row {row['scale']}/{row['draw']} failed: " + "; ".join(res.messages[-3:]))
    z = np.load(Path(run_dir) / "trajectory.npz")
    ros = study.classify(z["t"], z["q"], live).outcome
    q_off = simulate(offline).q
    diff = float(np.max(np.abs(z["q"] - q_off))) if z["q"].shape == q_off.shape else float("inf")
    rec = dict(zip(study.KEY_FIELDS, row_key(row)))
    rec.update(name=row["name"], offline=row["outcome"], ros=ros, agree=ros == row["outcome"], max_q_diff=diff,
               wall_s=round(wall, 1), argv=list(sys.argv))
    report(f"{row['name']} scale {row['scale']} draw {row['draw']} {row['law']} disturbance "
           f"x{float(row['disturbance_scale']):g}: offline {row['outcome']}, ROS {ros}, max |dq| {diff:.1e} ({wall:.0f} s)")
    return rec


def rerun_rows(rows: list[dict], runs_dir: Path, out: Path | None = None, report=print) -> list[dict]:
    """Re-run each row in runs_dir/row_K; each record appended to out/ros_rerun.jsonl when out is given."""
    records = []
    for k, row in enumerate(rows):
        rec = rerun(row, Path(runs_dir) / f"row_{k}", report)
        records.append(rec)
        if out is not None:
            with open(Path(out) / ROS_LOG, "a") as fh:
                fh.write(json.dumps(rec) + "\n")
    return records
