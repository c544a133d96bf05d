"""Rows of a Monte Carlo study re-run through the real ROS 2 system in lockstep keep their class."""
import json
import subprocess
import sys
from collections import Counter

import pytest

from conftest import CONFIG, ROOT
from ppc_formation_ros.study.report import report
from ppc_formation_ros.study.ros_rerun import ROS_LOG
from ppc_formation_ros.study.runner import RESULTS, Plan, load_config, read_results, run_study

pytestmark = pytest.mark.ros


def test_a_handful_of_rows_rerun_through_ros_keep_their_class_a_wrong_shape_among_them(tmp_path):
    # short rows (4 s at 100 Hz, where these draws' classes are already decided), offline first
    plan = Plan(configs=(load_config(str(CONFIG / "pentagon.yaml")),), scales=("0.6",), draws=(0, 2, 3),
                laws=("ppc", "robust_conventional"), disturbance_scales=(0.0, 2.0), master_seed=5,
                method="sampled", rate_hz=100.0, duration=4.0)
    study_dir = tmp_path / "study"
    run_study(plan, study_dir, workers=0, progress=False)
    rows = read_results(study_dir / RESULTS)
    assert any(r["outcome"] == "wrong_shape" and r["in_omega_f"] == "True" for r in rows)
    # the script's --examples: one row per class, and each law's deepest Omega_F start that ends in the wrong shape
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "monte_carlo_ros.py"), str(study_dir), "--examples",
                        "--runs", str(tmp_path / "runs")], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    records = [json.loads(line) for line in (study_dir / ROS_LOG).read_text().splitlines()]
    assert 4 <= len(records) <= 6 and all(rec["agree"] for rec in records)
    assert all(rec["max_q_diff"] <= 1e-9 for rec in records)
    classes = Counter(rec["ros"] for rec in records)
    assert classes["wrong_shape"] >= 1 and len(classes) >= 3
    by_key = {(x["scale"], x["draw"], x["law"], x["disturbance_scale"]): x["outcome"] for x in rows}
    for rec in records:
        assert by_key[(rec["scale"], str(rec["draw"]), rec["law"], str(rec["disturbance_scale"]))] == rec["ros"]
    text = report(study_dir, tmp_path / "r.md", tmp_path / "r.png", "report")
    assert f"the class is the offline one on {len(records)} of {len(records)}" in text
