"""A malformed or infeasible scenario: exit 2, one line naming the field, no traceback, no output."""
import copy
import subprocess
import sys

import pytest
import yaml

from conftest import CONFIG, ROOT

BASE = yaml.safe_load((CONFIG / "pentagon.yaml").read_text())


def mutate(fn):
    data = copy.deepcopy(BASE)
    fn(data)
    return data


def _set(path, value):
    def f(d):
        node = d
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return f


CASES = {
    "not minimally rigid": (lambda d: d["edges"].pop(), "edges", "not minimally rigid"),
    "not infinitesimally rigid": (
        _set(["target"], {"positions": [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]]}), "edges", "not infinitesimally rigid"),
    "d <= r_si + r_sj": (_set(["radii", "safety"], 0.6), "edges[0]", "collide"),
    "d >= r_cij": (_set(["radii", "sensing"], 1.5), "edges[1]", "cannot sense"),
    "wrong dimension of a position": (_set(["agents", 0, "initial"], [0.1, 0.2, 0.3]), "agents[0].initial", "dimension is 2"),
    "wrong dimension": (_set(["dimension"], 4), "dimension", "2 or 3"),
    "unknown agent id in an edge": (_set(["edges", 0], [1, 9]), "edges[0]", "unknown agent id"),
    "unknown agent id": (_set(["agents", 2, "id"], 7), "agents[2].id", "ids 1..5"),
    "duplicate edge": (_set(["edges", 6], [2, 1]), "edges[6]", "duplicate edge"),
    "NaN value": (_set(["agents", 1, "initial"], [float("nan"), 0.0]), "agents[1].initial[0]", "finite"),
    "inf value": (_set(["performance", "a"], float("inf")), "performance.a", "finite"),
    "no admissible funnel": (_set(["agents", 4, "initial"], [7.5, 1.2388]), "edges[3] (1,5)", "connectivity"),
    "mu_lower too large": (_set(["performance", "mu_lower"], 0.9), "performance.mu_lower", "d_ij - r_sij"),
    "unknown key": (_set(["controler"], {}), "scenario", "unknown key"),
    "bad law": (_set(["controller", "law"], "pid"), "controller.law", "must be one of"),
    "negative channel delay": (_set(["channel"], {"delay_ms": -3}), "channel.delay_ms", ">= 0"),
    "eval attempt": (_set(["disturbance", "components", 0, "amplitude"], "__import__('os')"), "amplitude", "number"),
}


def run(script, *args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / script), *map(str, args)],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("script", ["simulate.py", "check.py"])
def test_bad_scenario_exits_2_with_one_line_and_writes_nothing(case, script, tmp_path):
    fn, field, problem = CASES[case]
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(yaml.safe_dump(mutate(fn)))
    out = tmp_path / "out"
    args = [cfg] + (["--out", out] if script == "simulate.py" else [])
    r = run(script, *args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert field in lines[0] and problem in lines[0], lines[0]
    assert not out.exists()


def test_missing_file_and_invalid_yaml(tmp_path):
    r = run("simulate.py", tmp_path / "nope.yaml", "--out", tmp_path / "o")
    assert r.returncode == 2 and "cannot read" in r.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("agents: [1, 2\n")
    r = run("simulate.py", bad, "--out", tmp_path / "o")
    assert r.returncode == 2 and "invalid YAML" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_bad_command_line_override(tmp_path):
    r = run("simulate.py", CONFIG / "pentagon.yaml", "--rate", "-5", "--out", tmp_path / "o")
    assert r.returncode == 2 and "simulation.rate_hz" in r.stderr
    r = run("simulate.py", CONFIG / "pentagon.yaml", "--method", "sampled", "--rate", "333", "--duration", "0.01",
            "--out", tmp_path / "o")
    assert r.returncode == 2 and "whole number of periods" in r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, says", [
    (["scripts/check.py", "config/pentagon.yaml", "--rate", "10", "--disturbance-bound", "nan"],
     "argument --disturbance-bound: must be finite"),
    (["scripts/check.py", "config/pentagon.yaml", "--disturbance-bound", "1"], "--disturbance-bound: "),
    (["scripts/check.py", "scripts/check.py.not-there"], "cannot read"),
    (["scripts/simulate.py", "/bin/ls"], "not a text (UTF-8) file"),
    (["scripts/run_formation.py", "config/pentagon.yaml", "--timeout", "nan"], "argument --timeout: must be finite"),
    (["scripts/run_formation.py", "config/pentagon.yaml", "--timeout", "0"], "argument --timeout: must be > 0"),
    (["scripts/replay_bag.py", "x", "--rate", "inf"], "argument --rate: must be finite"),
    (["scripts/replay_bag.py", "x", "--clock", "-1"], "argument --clock: must be >= 0"),
    (["scripts/simulate.py", "config/pentagon.yaml", "--out", "README.md"], "README.md: File exists"),
    (["scripts/make_formation.py", "--agents", "5", "--dimension", "2", "--seed", "1", "--out", "config"],
     "config: Is a directory"),
    (["scripts/plot_run.py", "--frames", "3", "x"], "unrecognized arguments"),
    (["scripts/run_formation.py", "config/pentagon.yaml", "--hosts", "255"], "--hosts: at most 254"),
    (["scripts/run_formation.py", "config/pentagon.yaml", "--hosts", "2", "--domain-id", "7"],
     "it takes no --domain-id, --discovery-server or --discovery"),
])
def test_front_ends_refuse_bad_numbers_and_paths_in_one_line(args, says, tmp_path):
    """NaN and inf pass every `< 0` check: check.py called a NaN disturbance bound FEASIBLE. A
    path that cannot be written, a file that is not text, or an unknown option: one line, exit 2."""
    done = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, (done.returncode, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0], done.stderr
    assert "Traceback" not in done.stderr


def test_a_constant_disturbance_that_is_not_numbers_is_refused_by_name():
    from ppc_formation_ros.core.errors import ScenarioError
    from ppc_formation_ros.core.scenario import scenario_from_text

    for value in (["abc", 0], [{}, 1], ["1", 2]):
        data = copy.deepcopy(BASE)
        data["disturbance"] = {"components": [{"type": "constant", "agent": 1, "value": value}]}
        with pytest.raises(ScenarioError, match=r"value.*must be a list of 2 finite numbers"):
            scenario_from_text(yaml.safe_dump(data))
