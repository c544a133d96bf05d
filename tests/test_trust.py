"""Nobody outside the run steers a robot (docs/reliability.md "Threat model"): a foreign writer of
a control topic stops that robot before its data counts, and a measurement that cannot be true,
or is stamped ahead of the run's clock, is dropped without costing a genuine one. Every fault is
injected for real: an intruder node of no code of ours, and a rogue node that takes the world's
name."""
import json

import numpy as np
import pytest

from conftest import CONFIG, ROOT
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.launcher import run_formation
from ppc_formation_ros.launcher.processes import start_process

pytestmark = pytest.mark.ros


def _intruder(out, period: float, start: float):
    def factory(env, logs):
        return start_process("intruder", None, ["-p", f"period:={period!r}", "-p", f"start:={start!r}",
                                                "-p", f"output:={out}", "-p", "speed:=0.5"],
                             env, logs, script=ROOT / "tests" / "intruder_node.py")
    return factory


def _moved_by_disturbance_only(sc, z, agent: int) -> np.ndarray:
    """Per step, whether `agent` moved only by its disturbance (its velocity was zero)."""
    dist = sc.scaled_disturbance()
    t = z["t"]
    moved = np.diff(z["q"][:, agent - 1], axis=0)
    pushed = np.array([dist.integral(a, b)[agent - 1] for a, b in zip(t[:-1], t[1:])])
    return np.all(np.isclose(moved, pushed, rtol=0, atol=1e-12), axis=1)


@pytest.mark.flaky(reruns=1)  # real time on a shared 2-core machine: one retry for a scheduling stall
def test_a_foreign_writer_of_a_robots_commands_stops_that_robot_and_never_steers_it(tmp_path):
    """A plain rclpy node publishes on /agent_2/cmd_vel from t = 1 s of a real-time run, stamped
    one period ahead, at 0.5 m/s. Robot 2 stands still from within one period of the match to the
    end, never at the intruder's velocity; the run exits 0 with the foreign writer counted, and
    the others keep their edges."""
    sc = load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(method="sampled", duration=4.0)
    out = tmp_path / "intruder.json"
    res = run_formation(sc, "realtime", tmp_path / "run", plots=False, report=lambda m: None,
                        side_processes=[_intruder(out, sc.dt, 1.0)])
    assert res.exit_code == 0, res.messages
    s, said = res.summary, json.loads(out.read_text())
    assert said["sent"] > 100 and said["matched_at"] is not None
    assert s["foreign_writers"] == {"/agent_2/cmd_vel": 1}
    z = np.load(tmp_path / "run" / "trajectory.npz")
    still = _moved_by_disturbance_only(sc, z, 2)
    k_match = int(round(said["matched_at"] * sc.rate_hz))
    assert np.all(still[k_match + 1:]), np.flatnonzero(~still[k_match + 1:])[:5] + k_match + 1
    assert s["untrusted_steps"][1] >= len(still) - k_match - 2 and sum(s["untrusted_steps"]) == s["untrusted_steps"][1]
    i, j = sc.formation.edge_index
    others = (i != 1) & (j != 1)
    assert np.max(np.abs(z["e"][-1][others])) < 0.05
    dropped = s["dropped_messages"]  # each of its commands, ahead of the clock or of a topic not trusted
    assert dropped.get("stamp_future", 0) + dropped.get("untrusted", 0) >= said["sent"], dropped


def test_in_lockstep_a_foreign_writer_leaves_the_run_equal_to_the_clean_one_until_it_matched(tmp_path):
    """The same intruder in lockstep, from t = 0.5 s: the run goes on with robot 2 held (as under
    --on-agent-exit stop), and every step before robot 2 was held equals the offline oracle to 1e-9."""
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=1.5, rate_hz=1000.0)
    out = tmp_path / "intruder.json"
    res = run_formation(sc, "lockstep", tmp_path / "run", plots=False, report=lambda m: None,
                        side_processes=[_intruder(out, sc.dt, 0.5)])
    assert res.exit_code == 0, res.messages
    s = res.summary
    held = s["untrusted_steps"][1]
    assert held > 0 and s["foreign_writers"] == {"/agent_2/cmd_vel": 1} and s["complete"]
    z = np.load(tmp_path / "run" / "trajectory.npz")
    first = sc.steps - held  # held from there to the end
    oracle = simulate(sc)
    assert first >= 0.5 * sc.rate_hz - 1
    assert np.max(np.abs(z["q"][:first + 1] - oracle.q[:first + 1])) <= 1e-9
    assert np.all(_moved_by_disturbance_only(sc, z, 2)[first:])


@pytest.mark.flaky(reruns=1)
def test_implausible_and_future_measurements_are_dropped_and_cost_no_genuine_one(tmp_path):
    """A rogue node named as the world (so the writer check passes it) sends agent 1, after every
    /clock from 1 s to 3 s, a neighbour at 1e300, one beyond every sensing radius, one inside
    every collision radius, and the world's own newest rows stamped 1, 2 and 100 periods ahead.
    Each is dropped and counted by its reason; no genuine measurement is dropped (none as
    stamp_past: the watermark never moved), and agent 1 answers as often as the others."""
    sc = load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(method="sampled", duration=4.0)
    r_s, r_c = sc.edge_radii()
    rogue_out = tmp_path / "rogue.json"

    def rogue(env, logs):
        return start_process("rogue", None, [
            "-r", "__node:=world", "-p", "target:=1", "-p", f"neighbors:={sc.formation.neighbors(1)}",
            "-p", f"m:={sc.m}", "-p", "start:=1.0", "-p", "until:=3.0", "-p", "plausibility:=true",
            "-p", f"far:={2.0 * float(r_c.max())!r}", "-p", f"near:={0.5 * float(r_s.min())!r}",
            "-p", f"period:={sc.dt!r}", "-p", f"output:={rogue_out}", "-p", "use_sim_time:=false"],
            env, logs, script=ROOT / "tests" / "rogue_node.py")

    res = run_formation(sc, "realtime", tmp_path / "run", plots=False, side_processes=[rogue], report=lambda m: None)
    assert res.exit_code == 0, res.messages
    sent = json.loads(rogue_out.read_text())["sent"]
    assert min(sent.values()) >= 100 and len(sent) == 6, sent
    agent1 = json.loads((tmp_path / "run" / "logs" / "stats" / "agent_1.json").read_text())["dropped_messages"]
    assert agent1.get("implausible", 0) == sum(v for k, v in sent.items() if k.startswith("implausible"))
    assert agent1.get("stamp_future", 0) == sum(v for k, v in sent.items() if k.startswith("stamp_future"))
    assert "stamp_past" not in agent1 and set(agent1) == {"implausible", "stamp_future"}, agent1
    s = res.summary
    assert s["foreign_writers"] == {} and s["final_shape_error"] < 0.02
    assert s["unanswered_steps"][0] <= max(s["unanswered_steps"][1:]) + 5, s["unanswered_steps"]
