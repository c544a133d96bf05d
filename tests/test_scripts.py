"""The offline front ends, end to end, as a user runs them."""
import json
import subprocess
import sys

import numpy as np

from conftest import CONFIG, ROOT
from ppc_formation_ros.core.metrics import SUMMARY_KEYS


def run(*args):
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, timeout=300)


def test_simulate_sampled_writes_summary_npz_and_figures(tmp_path):
    out = tmp_path / "run"
    r = run(ROOT / "scripts" / "simulate.py", CONFIG / "maneuver.yaml", "--method", "sampled", "--rate", "500",
            "--duration", "1", "--out", out)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert tuple(s) == SUMMARY_KEYS
    assert s["method"] == "sampled" and s["rate_hz"] == 500 and s["steps"] == 500
    assert s["max_centroid_velocity_error"] < 1e-9
    z = np.load(out / "trajectory.npz")
    assert z["t"].shape == (501,) and z["t"][0] == 0.0 and z["t"][-1] == 1.0
    np.testing.assert_array_equal(z["t"], np.arange(501) / 500)
    assert z["q"].shape == (501, 5, 2)
    for key in ("e", "e_upper", "e_lower"):
        assert z[key].shape == (501, 7)
    assert np.all(z["e_lower"] < z["e"]) and np.all(z["e"] < z["e_upper"])
    for png in ("edge_errors", "trajectories", "error_norm", "centroid_velocity"):
        assert (out / "plots" / f"{png}.png").stat().st_size > 10_000


def test_simulate_continuous_tetrahedron_summary(tmp_path):
    out = tmp_path / "run"
    r = run(ROOT / "scripts" / "simulate.py", CONFIG / "tetrahedron.yaml", "--duration", "2", "--rate", "100",
            "--out", out, "--no-plots")
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["rate_hz"] is None and s["method"] == "continuous" and s["dimension"] == 3
    assert s["max_centroid_velocity_error"] is None
    assert s["real_time_factor"] == s["duration_s"] / s["wall_time_s"]
    assert np.load(out / "trajectory.npz")["q"].shape == (201, 4, 3)


def test_check_reports_rigidity_bounds_and_admissibility():
    r = run(ROOT / "scripts" / "check.py", CONFIG / "tetrahedron.yaml")
    assert r.returncode == 0, r.stderr
    assert "infinitesimally rigid" in r.stdout and "margin" in r.stdout
    assert "initial state: admissible" in r.stdout
    assert r.stdout.count("\n(") == 6  # one row per edge


def test_delay_loss_table_renders_a_cell_that_no_command_answered(tmp_path):
    """A cell whose run had no latency (None: no command answered a measurement) is rendered as
    such, and the rest of the page with it."""
    saved = json.loads((ROOT / "docs" / "delay_loss" / "results.json").read_text())
    saved["rows"][0]["latency_p99_ms"] = None
    (tmp_path / "results.json").write_text(json.dumps(saved))
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "delay_loss_table.py"), "--render",
                           str(tmp_path / "results.json"), "--doc", str(tmp_path / "page.md")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode in (0, 1), done.stderr
    row = [line for line in (tmp_path / "page.md").read_text().splitlines() if line.startswith("| 0 | 0 |")][0]
    assert "| none |" in row, row
