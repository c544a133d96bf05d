"""Real time that knows its limits (docs/reliability.md "Overloaded loops"): the tolerated loop
delay, the agents' own delay, the world's watch of it, the warm-up before the first step, and a
machine overloaded for real, with a CPU hog."""
import json
import os
from pathlib import Path

import numpy as np
import pytest

from conftest import CONFIG, ROOT
from ppc_formation_ros.core import laws
from ppc_formation_ros.core.feasibility import tolerated_delay_profile
from ppc_formation_ros.core.loop import DelayAdaptation, DelayProfile, LoopWatch, cap_scale_for_delay
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.nodes.warmup import sustained
from ros_helpers import wait_for


# ------------------------------------------------------------------------------------ the core
def test_the_cap_of_a_delay_follows_the_fastest_mode_that_delay_allows():
    c0 = 0.7
    assert cap_scale_for_delay(c0, 0, 0) == c0
    for d in (1, 3, 9):
        assert cap_scale_for_delay(c0, 0, d) == pytest.approx(c0 * laws.delay_kappa(d) / laws.delay_kappa(0))
        assert cap_scale_for_delay(c0, 0, d) < cap_scale_for_delay(c0, 0, d - 1)


def test_an_agent_follows_its_measured_delay_and_never_goes_below_the_declared_bound():
    rate = 500.0
    adapt = DelayAdaptation(rate, declared_steps=1, declared_scale=0.4)
    # 1.5 ms: under the declared period of delay, which stays
    assert all(adapt.add(0.0005, 0.001) is None for _ in range(DelayAdaptation.REESTIMATE_EVERY * 2))
    last = None
    for _ in range(DelayAdaptation.REESTIMATE_EVERY * 8):  # the loop slows: 9 ms, + the 0.5 ms hop
        last = adapt.add(0.004, 0.009) or last
    assert adapt.estimator.latency_s() == pytest.approx(0.0095)
    assert last == (4, pytest.approx(cap_scale_for_delay(0.4, 1, 4))) and adapt.d == 4  # floor(9.5 ms x 500 Hz)


def test_the_world_judges_a_sustained_share_of_late_commands_not_a_burst():
    watch = LoopWatch(n=3, rate_hz=100.0)
    ages = np.zeros(3, dtype=int)
    assert watch.window == 100
    for k in range(200):  # a burst of 5 late commands of agent 2 in a 100-step window: held
        late = ages.copy()
        if 40 <= k < 45:
            late[1] = 3
        assert watch.record(k, late, tolerated=1) is None
    lost = None
    for k in range(200, 260):  # then one command in five late: lost
        late = ages.copy()
        late[2] = 2 if k % 5 == 0 else 0
        judged = watch.record(k, late, tolerated=1)
        lost = lost or judged
    assert lost is not None and lost.agent == 3 and lost.late_share > 0.1 and lost.tolerated == 1
    assert watch.late_steps.tolist() == [0, 5, 12]


def test_a_silent_agent_is_late_once_the_same_process_answers_again_and_never_if_it_was_replaced():
    """A starved agent (silent, then answering again) is an overrun; a dead one replaced by a
    restarted process is not (core/loop.LoopWatch)."""
    silent, on_time = np.array([True, False]), np.zeros(2, dtype=bool)
    ages = np.array([20, 0])  # agent 1's command is old while it is silent

    def half_silent():  # a window of 100 steps, its second half with agent 1 silent
        watch = LoopWatch(n=2, rate_hz=100.0)
        for k in range(100):
            assert watch.record(k, ages * (k >= 50), tolerated=1, silent=silent if k >= 50 else on_time) is None
        return watch

    watch = half_silent()
    assert watch.late_steps.tolist() == [0, 0]
    lost = watch.resumed(0, 100, tolerated=1)
    assert lost is not None and lost.agent == 1 and lost.late_share == pytest.approx(0.5) and lost.starved
    assert watch.late_steps.tolist() == [50, 0]
    restarted = half_silent()
    restarted.forget(0)
    assert restarted.resumed(0, 100, tolerated=1) is None and restarted.late_steps.tolist() == [0, 0]


def test_the_tolerated_delay_shrinks_with_the_funnel_and_the_delay_aware_cap_holds_more():
    sc = load_scenario(CONFIG / "pentagon_realtime.yaml")
    ts, fixed = tolerated_delay_profile(sc, 1000.0)
    _, adaptive = tolerated_delay_profile(sc, 1000.0, adaptive=True)
    assert np.all(np.diff(fixed) <= 0) and np.all(np.diff(adaptive) <= 0)  # rho only shrinks
    assert fixed[-1] == 0 and adaptive[-1] > 0  # the declared cap holds no delay at the end; its own does
    _, conventional = tolerated_delay_profile(sc, 1000.0, "conventional")
    assert conventional.min() > adaptive.min()  # a small fixed gain: no funnel to hold
    profile = DelayProfile([0.0, 1.0, 2.0], [5, 2, 0])
    assert [profile.at(t) for t in (0.0, 0.5, 1.0, 1.9, 2.0, 9.0)] == [5, 5, 2, 2, 0, 0]


def test_a_rate_is_sustained_under_one_period_of_p99_latency_and_1_percent_unanswered():
    lat = np.full((100, 5), 0.0005)
    assert sustained(lat, 0.001)[0]
    lat[:2, 0] = np.nan  # 2 of 500 unanswered: 0.4 %
    assert sustained(lat, 0.001)[0]
    lat[:10, 1] = np.nan  # 12 of 500: 2.4 %
    ok, _, unanswered = sustained(lat, 0.001)
    assert not ok and unanswered == pytest.approx(0.024)
    slow = np.full((100, 5), 0.0005)
    slow[:3] = 0.0015  # 3 % of the answers take 1.5 periods: p99 over one period
    assert not sustained(slow, 0.001)[0]


# ----------------------------------------------------------------------------- through ROS
ros = pytest.mark.ros


@ros
def test_an_unsustainable_rate_is_refused_with_the_highest_rate_sustained_and_forced_it_runs(tmp_path):
    """At 5 kHz no loop of seven processes answers within its 0.2 ms period: the warm-up
    refuses the run (exit 2) and names the highest of rate / 2, / 4, ... that held; --force runs it,
    and the world's watch of the loop stops it (exit 3) or it holds (exit 0)."""
    from ppc_formation_ros.launcher import run_formation

    sc = load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(method="sampled", rate_hz=5000.0,
                                                                         duration=0.2)
    said = []
    res = run_formation(sc, "realtime", tmp_path / "refused", plots=False, report=said.append)
    assert res.exit_code == 2, said
    line = next(m for m in said if "not sustainable" in m)
    assert "warm-up at 5000 Hz" in line and "--force" in line
    held = [float(w.split(" Hz")[0]) for w in line.split("the highest rate sustained here is ")[1:]]
    assert not held or held[0] in (2500.0, 1250.0, 625.0, 312.5), line
    assert not (tmp_path / "refused" / "summary.json").exists()
    forced = run_formation(sc, "realtime", tmp_path / "forced", plots=False, report=lambda m: None, force=True)
    assert forced.exit_code in (0, 3), forced.messages
    assert forced.summary["steps"] > 0 and "not sustainable" in forced.summary["warmup"]


def _cmdline(pid: int) -> bytes:
    """A live process's command line, b"" once it is gone."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _may_use_fifo() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (PermissionError, OSError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


@ros
@pytest.mark.skipif(os.cpu_count() < 2, reason="the hog takes one CPU and leaves the run the other")
@pytest.mark.skipif(not _may_use_fifo(), reason="the hog needs SCHED_FIFO (root or CAP_SYS_NICE), as the loop has")
def test_a_loop_overloaded_by_a_cpu_hog_stops_its_robots_and_exits_3(tmp_path):
    """A recorded 500 Hz pentagon in real time, forced past its warm-up; at 1 s a hog takes one of
    the two CPUs at the control loop's own SCHED_FIFO priority. The commands fall more periods
    behind than the law holds: the world stops the robots (their last step moves them only by the
    disturbance), says why in one line, and the run exits 3 with the summary keys."""
    from ppc_formation_ros.launcher import run_formation
    from ppc_formation_ros.launcher.processes import start_process

    sc = load_scenario(CONFIG / "pentagon_realtime.yaml").with_overrides(method="sampled", rate_hz=500.0,
                                                                         duration=6.0)
    hog_out = tmp_path / "hog.json"

    def hog(env, logs):
        return start_process("cpu_hog", None, ["-p", "start:=1.0", "-p", "seconds:=4.0", "-p", "cpu:=1",
                                               "-p", f"output:={hog_out}"], env, logs, script=ROOT / "tests" / "cpu_hog.py")

    said = []
    res = run_formation(sc, "realtime", tmp_path / "run", plots=False, record=True, force=True,
                        side_processes=[hog], report=said.append)
    assert res.exit_code == 3, said
    hogged = json.loads(hog_out.read_text())
    assert hogged["started_at"] >= 1.0
    # the burning child ends by itself (its `seconds`) or by the run's stop signal, never lingers
    wait_for(lambda: b"cpu_hog" not in _cmdline(hogged["pid"]), 10, "the hog's child to end")
    line = next(m for m in said if m.startswith("overrun at t = "))
    assert "at 500 Hz (period 2 ms)" in line and "p99" in line and "sustained about" in line
    s = res.summary
    assert s["loop_lost_at"] is not None and s["loop_lost_at"] >= 1.0 and not s["complete"]
    assert max(s["overrun_steps"]) > 0 and len(s["overrun_steps"]) == sc.n
    assert max(s["late_commands"]) > 0 and any(m.startswith("commands that came more than one period") for m in said)
    z = np.load(tmp_path / "run" / "trajectory.npz")
    t, q = z["t"], z["q"]
    pushed = sc.scaled_disturbance().integral(t[-2], t[-1])
    np.testing.assert_allclose(q[-1] - q[-2], pushed, rtol=0, atol=1e-12)  # the robots stopped
    assert np.all(np.isfinite(q))


@pytest.mark.parametrize("delay_ms", [10, 20, 40])
def test_offline_a_delay_past_the_declared_bound_ends_with_exit_3_never_a_diverged_trajectory(tmp_path, delay_ms):
    """The pentagon at 100 Hz under a modelled delay of 1, 2 and 4 periods each way, its law
    declaring none: the loop goes unstable, and the run stops, with exit 3 and one line, at the
    first step that leaves the law's domain; its outputs hold the steps up to there, every one
    finite. Declaring the delay, the same run holds (exit 0)."""
    import subprocess
    import sys

    def run(*extra):
        out = tmp_path / f"run{len(extra)}"
        r = subprocess.run([sys.executable, str(ROOT / "scripts" / "simulate.py"), str(CONFIG / "pentagon_realtime.yaml"),
                            "--method", "sampled", "--delay-ms", str(delay_ms), "--no-plots", "--out", str(out), *extra],
                           capture_output=True, text=True, timeout=120)
        return r, json.loads((out / "summary.json").read_text()), np.load(out / "trajectory.npz")

    r, s, z = run()
    assert r.returncode == 3, r.stderr
    assert "the control loop was lost at t = " in r.stderr and "left the law's domain" in r.stderr
    assert s["loop_lost_at"] == z["t"][-1] < 10.0 and np.all(np.isfinite(z["q"]))
    r, s, z = run("--delay-bound-ms", str(2 * delay_ms))
    assert r.returncode == 0, r.stderr
    assert s["loop_lost_at"] is None and z["t"][-1] == 10.0
