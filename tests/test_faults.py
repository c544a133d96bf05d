"""Faults injected for real (docs/reliability.md): a rogue node publishing garbage, a SIGKILLed
agent under each exit policy, and a dead world. Every run is the real multi-process system."""
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import CONFIG, ROOT
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.launcher import run_formation
from ppc_formation_ros.launcher.processes import start_process
from ppc_formation_ros.nodes.world import SILENT_ACK_WAIT_S
from ros_helpers import bag_metadata, lingering_readers, run_in_thread, run_processes, started_at, wait_for

pytestmark = pytest.mark.ros

MEASUREMENT_REASONS = {"malformed", "layout", "non_finite", "neighbor_ids", "empty", "frame_id", "stamp_past"}
COMMAND_REASONS = {"malformed", "frame_id", "non_finite", "stamp_future"}


def _since_start(out: Path) -> float:
    start = started_at(out)
    return -1.0 if start is None else time.time() - start


def _agent_pid(out: Path, agent: int) -> int:
    ns = f"__ns:=/agent_{agent}".encode()
    for pid, cmd in run_processes(out).items():
        if ns in cmd:
            return pid
    raise AssertionError(f"no process for agent {agent}")


def _kill_agent_after(out: Path, agent: int, seconds: float, timeout: float = 120.0) -> float:
    """SIGKILL the agent's process `seconds` of wall time after the world's first step (in real
    time, that is its sim time); returns the time since the first step when it was killed."""
    wait_for(lambda: _since_start(out) >= seconds, timeout, f"{seconds} s after the first step")
    os.kill(_agent_pid(out, agent), signal.SIGKILL)
    return _since_start(out)


def _log_tail(log: Path, lines: int = 3) -> str:
    """A log's last lines on one line, for an assertion's message."""
    return " | ".join(log.read_text(errors="replace").splitlines()[-lines:])


def _killed_run(sc, mode, out, agent, after, **kw):
    """The run, with `agent`'s process SIGKILLed `after` s past the first step; its result."""
    t, box = run_in_thread(sc=sc, mode=mode, out=out, plots=False, **kw)
    _kill_agent_after(out, agent, after)
    t.join(timeout=180)
    return box["r"]


def _standing_still(sc, z, agent: int) -> np.ndarray:
    """Per step of the trajectory `z`, whether `agent` moved only by its disturbance (its
    velocity was zero)."""
    dist = sc.scaled_disturbance()
    tk = z["t"]
    moved = np.diff(z["q"][:, agent - 1], axis=0)
    pushed = np.array([dist.integral(a, b)[agent - 1] for a, b in zip(tk[:-1], tk[1:])])
    return np.all(np.isclose(moved, pushed, rtol=0, atol=1e-12), axis=1)


def _trailing(flags) -> int:
    return len(flags) - (np.flatnonzero(~np.asarray(flags))[-1] + 1 if (~np.asarray(flags)).any() else 0)


# real time on a shared 2-core machine: one retry for a scheduling stall (pytest-rerunfailures)
@pytest.mark.flaky(reruns=1)
def test_rogue_measurements_and_commands_are_dropped_counted_and_reported(tmp_path):
    """A rogue node publishes every kind of malformed measurement to agent 1 and malformed
    commands to the world during a real-time run: the run exits 0 with the right shape, and
    the counts and /diagnostics name each reason."""
    sc = load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(method="sampled", duration=5.0)
    rogue_out = tmp_path / "rogue.json"

    def rogue(env, logs):
        return start_process("rogue", None, ["-p", "target:=1", "-p", f"neighbors:={sc.formation.neighbors(1)}",
                                             "-p", f"m:={sc.m}", "-p", "start:=1.0", "-p", "until:=3.0",
                                             "-p", f"output:={rogue_out}", "-p", "use_sim_time:=false"],
                             env, logs, script=ROOT / "tests" / "rogue_node.py")

    res = run_formation(sc, "realtime", tmp_path / "run", plots=False, side_processes=[rogue], report=lambda m: None)
    assert res.exit_code == 0, res.messages
    s = res.summary
    assert s["final_shape_error"] < 0.02 and s["complete"]
    agent1 = json.loads((tmp_path / "run" / "logs" / "stats" / "agent_1.json").read_text())["dropped_messages"]
    world = json.loads((tmp_path / "run" / "logs" / "stats" / "world.json").read_text())["dropped_messages"]
    assert MEASUREMENT_REASONS <= set(agent1), agent1
    assert COMMAND_REASONS <= set(world), world
    for reason, count in s["dropped_messages"].items():
        assert count == agent1.get(reason, 0) + world.get(reason, 0) + _others(tmp_path / "run", reason)
    reported = set(json.loads(rogue_out.read_text())["reported"])
    assert {f"/agent_1/neighbors:{r}" for r in MEASUREMENT_REASONS} <= reported, reported
    assert {f"/agent_1/cmd_vel:{r}" for r in COMMAND_REASONS} <= reported, reported
    assert "dropped a message on /agent_1/neighbors" in (tmp_path / "run" / "logs" / "agent_1.log").read_text()


def test_garbage_for_the_viewers_is_dropped_and_the_recorded_run_ends_well(tmp_path):
    """A rogue node sends garbage on /world/poses and /agent_1/edges during a recorded lockstep
    run. Only the markers node, in the recorder's process, decodes those, and must not take the
    recorder down: the run exits 0, the markers go on to the end, and their drops are counted in
    summary.json. The recorder's tap is the only reader of those topics (besides the rogue's own):
    the markers draw what it takes (nodes/recorder.with_markers), so the world's and the agents'
    writers have no reader more to deliver to and wait for."""
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=2.5)
    rogue_out = tmp_path / "rogue.json"

    def rogue(env, logs):
        return start_process("rogue", None, ["-p", "target:=1", "-p", "viewers:=true", "-p", "start:=0.5",
                                             "-p", "until:=2.0", "-p", f"output:={rogue_out}"],
                             env, logs, script=ROOT / "tests" / "rogue_node.py")

    out = tmp_path / "run"
    res = run_formation(sc, "lockstep", out, plots=False, record=True, side_processes=[rogue], report=lambda m: None)
    assert res.exit_code == 0, res.messages
    said = json.loads(rogue_out.read_text())
    sent = said["sent"]
    assert set(sent) == {"/world/poses:malformed", "/agent_1/edges:malformed"} and min(sent.values()) >= 2, sent
    assert said["readers"] == {"/world/poses": ["recorder_tap"], "/agent_1/edges": ["recorder_tap"]}, said["readers"]
    markers = json.loads((out / "logs" / "stats" / "markers.json").read_text())["dropped_messages"]
    assert markers.get("malformed", 0) >= sum(sent.values()) // 2, markers  # at least those without a stamp
    assert res.summary["dropped_messages"]["malformed"] >= markers["malformed"]
    assert res.summary["bag_lost_messages"] == {}
    drawn = int(re.search(r"published (\d+) MarkerArrays", (out / "logs" / "recorder.log").read_text()).group(1))
    assert drawn >= sc.duration * 20 - 2, drawn  # 20 a second of sim time, to the end


def _others(out: Path, reason: str) -> int:
    total = 0
    for path in (out / "logs" / "stats").glob("*.json"):
        if path.stem not in ("agent_1", "world"):
            total += json.loads(path.read_text())["dropped_messages"].get(reason, 0)
    return total


# real time on a shared 2-core machine: one retry for a scheduling stall (pytest-rerunfailures)
@pytest.mark.flaky(reruns=1)
@pytest.mark.parametrize("discovery", ["auto", "server"])
def test_realtime_restart_rejoins_with_the_original_funnel(tmp_path, discovery):
    """With LOCALHOST-style discovery (the default up to 32 processes) and with a Discovery
    Server (the default past 32): the restarted agent meets the others again through it."""
    sc = load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(method="sampled", duration=10.0)
    out = tmp_path / "run"
    t, box = run_in_thread(sc=sc, mode="realtime", out=out, plots=False, on_agent_exit="restart",
                           discovery_mode=discovery)
    state = out / "state" / "agent_3.json"
    wait_for(state.exists, 120, "agent 3's funnel state")
    before = json.loads(state.read_text())
    killed_at = _kill_agent_after(out, 3, 3.0)
    t.join(timeout=180)
    res = box["r"]
    assert res.exit_code == 0, res.messages
    s = res.summary
    assert s["agent_restarts"] == [0, 0, 1, 0, 0]
    assert s["final_shape_error"] < 0.01
    assert 2.9 <= killed_at < 5.0
    log = (out / "logs" / "agent_3.log").read_text()
    assert "restarted after exit code -9" in log and "resumed its Algorithm 1 funnel of t = 0" in log
    assert json.loads(state.read_text()) == before  # the same funnel, never recomputed
    stale = s["stale_command_steps"]
    assert stale[2] > 0 and max(stale[:2] + stale[3:]) <= 50, stale  # it was gone a while; the others hardly
    # and none of the others stalled while it was dead (on shared memory, all of them did, and
    # others stalled briefly after the rejoin: docs/reliability.md)
    episodes = _stale_episodes((out / "logs" / "world.log").read_text())
    down, back = episodes[3][0]  # from the kill to its first fresh command
    # sim time lags the wall clock of the kill when the world runs behind real time: at RTF 0.9
    # on a slow machine, a kill 3.0 s after the first step can come at t = 2.79 s
    assert 0.85 * killed_at <= down < 5.0 and back > down, episodes
    # it hears the run again at once: same-port LOCALHOST rejoins took 0.16-0.27 s of sim time,
    # and a Discovery Server's 1.02-1.04 s with Fast DDS's 450 ms rounds, 0.44 s with ours
    # (discovery.SERVER_SYNC_PERIOD_NS)
    assert back - down < 0.8, episodes
    assert not [(a, e) for a, es in episodes.items() if a != 3 for e in es if down <= e[0] < back], episodes


def _stale_episodes(world_log: str) -> dict:
    """{agent: [(t_stale, t_fresh), ...]} from the world's log lines (docs/reliability.md)."""
    out: dict = {}
    for m in re.finditer(r"t = ([0-9.]+) s: agent (\d+)'s command is (stale|fresh again)", world_log):
        t, a = float(m[1]), int(m[2])
        if m[3] == "stale":
            out.setdefault(a, []).append((t, float("inf")))
        elif out.get(a):
            out[a][-1] = (out[a][-1][0], t)
    return out


def test_lockstep_kill_and_restart_leaves_the_trajectory_unchanged(tmp_path):
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=1.5, frame_seed=5)
    out = tmp_path / "run"
    res = _killed_run(sc, "lockstep", out, 3, 0.3, on_agent_exit="restart")
    assert res.exit_code == 0, res.messages
    assert res.summary["agent_restarts"] == [0, 0, 1, 0, 0] and res.summary["complete"]
    assert "rejoined" in (out / "logs" / "world.log").read_text()
    q = np.load(out / "trajectory.npz")["q"]
    assert np.max(np.abs(q - simulate(sc).q)) < 1e-9  # the offline oracle of an uninterrupted run
    # the restarted agent's new writer is its own node's: no foreign writer, no robot held
    assert res.summary["foreign_writers"] == {} and not any(res.summary["untrusted_steps"])


# real time on a shared 2-core machine: one retry for a scheduling stall (pytest-rerunfailures)
@pytest.mark.flaky(reruns=1)
def test_stop_policy_leaves_the_robot_standing_and_the_others_finish(tmp_path):
    sc = load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(method="sampled", duration=5.0)
    out = tmp_path / "run"
    res = _killed_run(sc, "realtime", out, 3, 2.0, on_agent_exit="stop", record=True)
    assert res.exit_code == 0, res.messages
    # the recorder did not wait out its drain_timeout (30 s) for the killed agent's last step,
    # nor DDS's 20 s lease for the dead writers to leave: their newest messages were from the kill
    said = (out / "logs" / "recorder.log").read_text()
    assert "whose writers left or stopped" in said and "/agent_3/cmd_vel" in said, said
    assert "stopping without" not in said, said
    assert res.summary["bag_lost_messages"] == {}
    s = res.summary
    stale = s["stale_command_steps"]
    assert stale[2] > 100 and max(stale[:2] + stale[3:]) < 20, stale  # agent 3, for the rest of the run
    still = _standing_still(sc, np.load(out / "trajectory.npz"), 3)
    assert 100 < _trailing(still) <= stale[2]  # standing still from the kill to the end
    assert not still[:100].all()  # it did move before


def test_realtime_agent_killed_within_the_last_command_timeout_does_not_hold_the_end(tmp_path):
    """In real time, an agent killed less than command_timeout before the end is not stale yet
    when the run ends; it is taken as gone because it never answered the last measurement, so
    the world waits SILENT_ACK_WAIT_S for its dead reader, not until DDS's 20 s lease drops it.
    A 3 s command timeout (300 periods) makes the window wide enough to hit."""
    sc = load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(duration=3.0)
    out = tmp_path / "run"
    t, box = run_in_thread(sc=sc, mode="realtime", out=out, plots=False, on_agent_exit="stop",
                           record=False, stale_periods=300.0)
    _kill_agent_after(out, 3, 1.5)
    t.join(timeout=180)
    ended = time.time() - started_at(out)
    res = box["r"]
    assert res.exit_code == 0, res.messages
    assert res.summary["complete"] and max(res.summary["stale_command_steps"]) == 0  # never stale
    said = (out / "logs" / "world.log").read_text()
    assert "agent 3's process stopped; not waiting longer" in said, said
    assert "not every sample was acknowledged" not in said, said
    # the world's own end: SILENT_ACK_WAIT_S after its last step's answers, not the dead
    # reader's lease (20 s after the kill)
    at = {m[2]: float(m[1]) for m in re.finditer(r"\[(\d+\.\d+)\] \[world\]: (done|/agent_3/neighbors)", said)}
    waited = at["/agent_3/neighbors"] - at["done"]
    assert SILENT_ACK_WAIT_S - 0.1 < waited < SILENT_ACK_WAIT_S + 1.0, (waited, said)
    # and the whole run, the launcher's teardown in it, ended well before that lease
    timeline = "\n".join(f"{p.name}: {_log_tail(p)}" for p in sorted((out / "logs").glob("*.log")))
    assert ended < 1.5 + 20.0 - 2.0, (ended, timeline)


def test_lockstep_stop_policy_takes_a_silent_agent_as_stopped_and_the_others_finish(tmp_path):
    """In lockstep, the world waits agent_loss_timeout (2 s) for a killed agent, then takes it as
    stopped (zero velocity) and steps on without it: the others finish, and from the step it
    missed, agent 3 moves only by its disturbance."""
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=1.5)
    out = tmp_path / "run"
    res = _killed_run(sc, "lockstep", out, 3, 0.3, on_agent_exit="stop")
    assert res.exit_code == 0, res.messages
    s = res.summary
    assert s["complete"] and s["steps"] == sc.steps
    stale = s["stale_command_steps"]
    assert stale[2] > 100 and max(stale[:2] + stale[3:]) == 0, stale
    z = np.load(out / "trajectory.npz")
    still = _standing_still(sc, z, 3)
    assert _trailing(still) == stale[2], (_trailing(still), stale[2])  # standing still from then to the end
    assert not still[:100].all()  # it did move before
    # the others went on with their own law: not the oracle of an uninterrupted run
    assert np.max(np.abs(z["q"] - simulate(sc).q)) > 1e-6


def test_fail_policy_exits_1_and_keeps_the_partial_run_and_a_complete_bag(tmp_path):
    from rosbags.highlevel import AnyReader

    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=2.0)
    out = tmp_path / "run"
    res = _killed_run(sc, "lockstep", out, 3, 0.3, record=True, on_agent_exit="fail")
    assert res.exit_code == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and 0 < s["steps"] < sc.steps
    z = np.load(out / "trajectory.npz")
    assert len(z["t"]) == s["steps"] + 1 and np.all(np.isfinite(z["q"]))
    meta, counts = bag_metadata(out / "bag")
    with AnyReader([out / "bag"]) as reader:
        assert sum(1 for _ in reader.messages()) == meta["message_count"]
    assert counts["/world/poses"] >= s["steps"] + 1  # everything the trajectory holds was recorded
    assert s["bag_lost_messages"] == {}
    steps = s["steps"]  # the world published step `steps` too, and waited for agent 3's answer
    for i in range(1, sc.n + 1):
        assert steps <= counts[f"/agent_{i}/neighbors"] <= steps + 1, (i, counts)
        if i != 3:
            assert steps <= counts[f"/agent_{i}/cmd_vel"] <= steps + 1, (i, counts)
            assert counts[f"/agent_{i}/edges"] == counts[f"/agent_{i}/cmd_vel"], (i, counts)
    assert counts["/agent_3/cmd_vel"] <= steps, counts  # it was killed before it answered that step


@pytest.mark.parametrize("config, node, line", [("pentagon.yaml", "world", "world failed"),
                                                ("maneuver.yaml", "leader", "leader exited early with code -9")])
def test_a_dead_world_or_leader_is_reported_within_a_second(tmp_path, config, node, line):
    sc = load_scenario(CONFIG / config).with_overrides(method="sampled", duration=20.0)
    out = tmp_path / "run"
    said = []
    t, box = run_in_thread(sc=sc, mode="lockstep", out=out, plots=False,
                           report=lambda m: said.append((time.monotonic(), m)))
    wait_for(lambda: _since_start(out) >= 0.3, 120, "the world to step")
    pid = next(p for p, cmd in run_processes(out).items() if f"ppc_formation_ros.nodes.{node}".encode() in cmd)
    os.kill(pid, signal.SIGKILL)
    killed = time.monotonic()
    t.join(timeout=60)
    assert box["r"].exit_code == 1
    when = [at for at, m in said if m.startswith(line)]
    assert when and when[0] - killed < 1.0, said[-3:]
    assert not run_processes(out)  # and the run's other processes were stopped


def test_an_agent_restarted_as_often_as_allowed_fails_the_run(tmp_path):
    """--on-agent-exit restart with --max-restarts 0: the first exit is one too many."""
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=3.0)
    res = _killed_run(sc, "lockstep", tmp_path / "run", 3, 0.3, on_agent_exit="restart", max_restarts=0)
    assert res.exit_code == 1, res.messages
    assert any("agent_3 exited with code -9 (it was restarted 0 times already): stopping the run" in m
               for m in res.messages), res.messages
    assert res.summary["agent_restarts"] == [0] * 5 and not res.summary["complete"]


def test_a_launcher_killed_hard_takes_its_nodes_with_it(tmp_path):
    """SIGKILL to the launcher (it cannot stop anything itself): every node process of its run
    gets SIGTERM from the kernel (PR_SET_PDEATHSIG) and ends, so nothing is left on a domain
    whose lock is free again."""
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "run_formation.py"), str(CONFIG / "pentagon.yaml"),
                          "--duration", "60", "--out", str(out), "--no-plots"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for(lambda: _since_start(out) >= 0.3, 120, "the world to step")
        assert len(run_processes(out)) >= 7, run_processes(out)  # world, 5 agents, recorder
        p.kill()
        p.wait(timeout=10)
        wait_for(lambda: not run_processes(out), 30, "the nodes to end with their launcher")
    finally:
        for pid in run_processes(out):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("how, code", [("ok", 0), ("fail", 1)])
def test_a_node_whose_teardown_hangs_after_it_ended_well_does_not_fail_the_run(tmp_path, how, code):
    """A node process of the run whose rclpy teardown blocks (tests/stuck_teardown_node.py) is
    cut short by its guard: if its work had ended well the run is complete and says so, if it
    was failing the run fails."""
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=0.5)

    def stuck(env, logs):
        return start_process("stuck", None, [], env, logs, script=ROOT / "tests" / "stuck_teardown_node.py",
                             extra_args=[how])

    t0 = time.monotonic()
    res = run_formation(sc, "lockstep", tmp_path / "run", plots=False, side_processes=[stuck], report=lambda m: None)
    took = time.monotonic() - t0
    said = "\n".join(res.messages)
    assert res.exit_code == code, said
    # rclpy's own teardown hang (the one nodes/spin.py guards against) may also catch a real node
    # of the run: the line then names it beside "stuck"
    cut = re.search(r"rclpy's teardown hung in (.+?) after the work was done", said)
    assert ("stuck" in (cut.group(1).split(", ") if cut else [])) == (how == "ok"), said
    assert "Timeout (0:00:01)!" in (tmp_path / "run" / "logs" / "stuck.log").read_text()  # its stacks
    if how == "ok":
        assert res.summary["complete"]
    assert took < 60, took


def test_a_world_that_timed_out_on_agents_shows_their_log_tails(tmp_path):
    """A world that timed out waiting for agents ends its error with the log tail of the process
    that runs each agent it waited for (at most 3), not only "no command yet from agents [39]"."""
    from ppc_formation_ros.launcher.processes import Proc
    from ppc_formation_ros.launcher.results import stuck_agents

    def proc(name, agents, text):
        log = tmp_path / f"{name}.log"
        log.write_text(text)
        return Proc(name=name, cmd=[], env={}, log=log, popen=None, agents=agents)

    world = proc("world", (), "[world] started\n[world] error: no progress for 20 s at step 0: no command yet "
                              "from agents [12, 39]\n")
    procs = [world, proc("agents_1-10", tuple(range(1, 11)), "fine\n"),
             proc("agents_11-20", tuple(range(11, 21)), "[agent_12] waiting for its link\n"),
             proc("agent_39", (39,), "[agent_39] Traceback: boom\n")]
    text = stuck_agents(world, procs)
    assert "agents_11-20" in text and "waiting for its link" in text and "boom" in text
    assert "agents_1-10" not in text
    assert stuck_agents(proc("w2", (), "[world] error: timed out waiting for endpoints\n"), procs) == ""


def _stalled_run(out: Path, pid_of, expect: int = 0, **kw):
    """A 4 s real-time pentagon whose process `pid_of()` is SIGSTOPped for 0.4 s, 1 s after the
    first step; its result (exit `expect` asserted) and every node's stats."""
    sc = load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(method="sampled", duration=4.0)
    t, box = run_in_thread(sc=sc, mode="realtime", out=out, plots=False, **kw)
    wait_for(lambda: _since_start(out) >= 1.0, 120, "1 s after the first step")
    pid = pid_of()
    os.kill(pid, signal.SIGSTOP)
    time.sleep(0.4)
    os.kill(pid, signal.SIGCONT)
    t.join(timeout=180)
    res = box["r"]
    assert res.exit_code == expect, res.messages
    return res, {p.stem: json.loads(p.read_text()) for p in (out / "logs" / "stats").glob("*.json")}


# real time on a shared 2-core machine: one retry for a scheduling stall (pytest-rerunfailures)
@pytest.mark.flaky(reruns=1)
def test_a_stalled_agent_answers_the_newest_measurement_not_its_backlog(tmp_path):
    """SIGSTOP agent 3 of a real-time run for 0.4 s (40 periods): once resumed it answers the
    newest measurement, and the 40 it slept through are never answered (answered in turn, each
    command would act up to 0.4 s late). The others are untouched, and the run ends at once: a
    real-time agent sends no stale zeros after the last step, which would keep a recorder (and so
    every agent) waiting 30 s."""
    out = tmp_path / "run"
    res, stats = _stalled_run(out, lambda: _agent_pid(out, 3), record=True)
    skipped = {i: stats[f"agent_{i}"]["skipped_measurements"] for i in range(1, 6)}
    unanswered = res.summary["unanswered_steps"]  # from the world's latencies: a step no command answered
    assert skipped[3] >= 30 and unanswered[2] >= 30, (skipped, unanswered)
    others = [i for i in range(1, 6) if i != 3]
    assert all(unanswered[i - 1] < unanswered[2] - 20 for i in others), unanswered
    assert all(skipped[i] <= unanswered[i - 1] for i in range(1, 6)), (skipped, unanswered)  # a skip is never answered
    assert lingering_readers(out) == []
    # each queued measurement is validated in turn, so none is "stamp_future" against a /clock
    # still queued behind it (a reader of depth 1, tried first, jumped that far and dropped one)
    assert not res.summary["dropped_messages"], res.summary["dropped_messages"]
    assert res.summary["complete"] and res.summary["final_shape_error"] < 0.05, res.summary


def test_a_stalled_process_of_every_agent_is_a_lost_loop(tmp_path):
    """SIGSTOP the one process of all five agents of a real-time run for 0.4 s (40 periods): every
    robot's command goes stale and the robots stop, as for one stalled agent, but nothing runs
    the loop. When the same process answers again, its silent steps count as late (40 % of the
    100-step window), and the run exits 3 with the overrun line (docs/reliability.md "Overloaded
    loops")."""
    out = tmp_path / "run"
    res, _ = _stalled_run(out, lambda: next(pid for pid, cmd in run_processes(out).items()
                                            if b"ppc_formation_ros.nodes.world" not in cmd),
                          expect=3, agents_per_process=5)
    assert any(m.startswith("overrun at t = ") and "the loop was starved" in m for m in res.messages), res.messages
    s = res.summary
    assert s["loop_lost_at"] >= 1.0 and not s["complete"] and max(s["overrun_steps"]) >= 30, s


def test_a_stalled_world_gets_stale_zeros_that_are_not_counted_as_invalid(tmp_path):
    """SIGSTOP the world of a real-time run for 0.4 s (40 periods): every agent hears no
    measurement for more than measurement_timeout and commands zero at once, then every
    stale_zero_period (0.1 s), not every period, which would flood a world too slow for real
    time. Each zero is stamped with the newest measurement the agent has, a step the world
    already holds: it counts them per agent (repeated_zero_commands), and they are not invalid
    messages (not stamp_past)."""
    from ppc_formation_ros.nodes.agent import STALE_ZERO_PERIOD_S

    out = tmp_path / "run"
    res, stats = _stalled_run(out, lambda: next(p for p, cmd in run_processes(out).items()
                                                if b"ppc_formation_ros.nodes.world" in cmd))
    dt = load_scenario(CONFIG / "pentagon_realtime.yaml").dt
    for i in range(1, 6):
        a = stats[f"agent_{i}"]
        periods, zeros = a["stale_measurement_periods"], a["stale_zero_commands"]
        spells = (out / "logs" / f"agent_{i}.log").read_text().count("s: commanding zero")
        assert periods >= 20 and spells >= 1, (i, a)  # stale through most of the stall
        # one zero when a stale spell begins, then one per STALE_ZERO_PERIOD_S (each period before)
        assert 1 <= zeros <= spells + periods * dt / STALE_ZERO_PERIOD_S < periods, (i, a, spells)
    assert "stamp_past" not in stats["world"]["dropped_messages"], stats["world"]
    assert sum(stats["world"]["repeated_zero_commands"]) > 0, stats["world"]
    assert not res.summary["dropped_messages"], res.summary["dropped_messages"]


@pytest.mark.parametrize("policy,first_answer", [("wait", 1.0), ("zero", 1.0), ("wait", 4.0), ("zero", 4.0)])
def test_a_first_step_after_a_long_discovery_gets_the_full_timeouts(tmp_path, policy, first_answer):
    """Discovery at n = 100 can outlast the step timeout, so the world counts each step's wait
    from when it sent the step. Here stand-in agents appear only after a whole step timeout and
    answer step 0 after 1 s (two watchdog periods, less than either timeout): the world must wait
    for them, take nobody as stopped (on_agent_loss 'zero' too), and complete. Step 0 ends the
    start-up handshake (an agent answers it once its command link is up, which a loaded Discovery
    Server may deliver late), so it gets the start timeout, for the step and for taking an agent
    as stopped: an answer after 4 s, more than both timeouts, still completes with nobody stopped."""
    from ppc_formation_ros.launcher.environment import isolated_env, unique_domain
    from ppc_formation_ros.launcher.parameters import write_parameters
    from ppc_formation_ros.launcher.processes import stop_all

    step_timeout, loss_timeout = 3.0, 2.0
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=0.005)
    logs = tmp_path / "logs"
    logs.mkdir()
    path = write_parameters(sc, "lockstep", tmp_path, tmp_path / "world.npz")
    params = yaml.safe_load(path.read_text())
    params["/world"]["ros__parameters"].update(step_timeout=step_timeout, agent_loss_timeout=loss_timeout,
                                               on_agent_loss=policy)
    path.write_text(yaml.safe_dump(params))
    with unique_domain() as domain:
        env = isolated_env(domain)
        world = start_process("world", "ppc_formation_ros.nodes.world", ["--params-file", str(path)], env, logs)
        late = start_process("late_agents", None, ["-p", f"n:={sc.n}", "-p", f"m:={sc.m}",
                                                   "-p", f"join_after:={step_timeout + 0.5}",
                                                   "-p", f"first_answer_after:={first_answer}"],
                             env, logs, script=ROOT / "tests" / "late_agents.py")
        try:
            world.popen.wait(timeout=90)
        finally:
            stop_all([world, late], lambda m: None)
    said = (logs / "world.log").read_text()
    waited = float(re.search(r"all endpoints matched after ([\d.]+) s", said)[1])
    assert waited > step_timeout, said  # the case under test: discovery took longer than a step timeout
    assert world.popen.returncode == 0, said
    assert "answered step 0 for 5 agents" in (logs / "late_agents.log").read_text()
    assert "taken as stopped" not in said and f"done: {sc.steps} steps" in said, said


@pytest.mark.parametrize("content", [json.dumps({"agent": 2, "neighbors": [1, 3], "funnel": {}}),  # agent 2's
                                     json.dumps({"agent": 1, "neighbors": [2, 3], "funnel": {}}),  # another graph
                                     "{not json"])
def test_a_state_file_of_another_agent_or_graph_is_refused_with_exit_2(tmp_path, content):
    """A restarted agent resumes the Algorithm 1 funnel in its state file (docs/reliability.md),
    never one that belongs to another agent or graph, or a torn file: it refuses to start, with
    the exit code of bad input."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from ppc_formation_ros.launcher.environment import isolated_process_env
    from ppc_formation_ros.launcher.parameters import agent_parameters
    from ppc_formation_ros.nodes.agent import AgentNode
    from ppc_formation_ros.nodes.spin import NodeFailed

    sc = load_scenario(CONFIG / "pentagon.yaml")
    state = tmp_path / "agent_1.json"
    state.write_text(content)
    params = dict(agent_parameters(sc, 1, sc.law, sc.dt, wait_for_feedforward=True), state_file=str(state))
    with isolated_process_env():
        ctx = Context()
        try:
            rclpy.init(context=ctx)
            with pytest.raises(NodeFailed, match=r"state_file .*agent_1\.json: unreadable funnel state") as err:
                AgentNode(context=ctx, namespace="/agent_1",
                          parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
            assert err.value.code == 2
        finally:
            ctx.try_shutdown()
