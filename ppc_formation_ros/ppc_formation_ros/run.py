"""The multi-process orchestration behind scripts/run_formation.py.

It starts the world, the leader (if the scenario has one) and one process per agent, each as
`sys.executable` in its own process, on a unique ROS_DOMAIN_ID with discovery limited to this
machine. It waits for the world to finish, stops everything cleanly (SIGINT, then SIGTERM,
then SIGKILL after grace periods, reporting any process it had to kill), and then writes the run
directory from the world's ground truth with the same code as the offline simulator.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ppc_formation_msgs_py import topics

from .core.controller import AgentSpec
from .core.feasibility import analyze
from .core.scenario import Scenario
from .core.simulate import make_trajectory
from .executables import node_command
from .ros_env import isolated_env, unique_domain
from .run_io import write_run
from .viewers import recorded_viewer_topics, start_viewers, viewer_parameters

SIGINT_GRACE_S = 5.0
SIGTERM_GRACE_S = 3.0


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log: Path
    killed_with: str | None = None
    asked_to_stop: bool = False  # we sent it SIGINT: dying of that signal is a clean stop

    @property
    def returncode(self):
        return self.popen.poll()


@dataclass
class RunResult:
    exit_code: int
    summary: dict | None = None
    messages: list[str] = field(default_factory=list)


def agent_parameters(sc: Scenario, agent: int, law: str, dt: float, wait_for_feedforward: bool) -> dict:
    """The agent node's parameters: its own data, its neighbours' static data, the law."""
    s = AgentSpec.from_scenario(sc, agent, law=law, dt=dt)
    p = s.performance
    return {
        "agent_id": agent, "dimension": sc.m, "neighbors": list(s.neighbors),
        "distances": [float(x) for x in s.d], "neighbor_safety_radii": [float(x) for x in s.neighbor_r_s],
        "neighbor_sensing_radii": [float(x) for x in s.neighbor_r_c],
        "neighbor_degrees": list(s.neighbor_degrees), "safety_radius": float(s.r_s),
        "sensing_radius": float(s.r_c), "law": law, "k": float(s.k), "mu": p.mu, "mu_upper": p.mu_upper,
        "mu_lower": p.mu_lower, "rho0": p.rho0, "rho_inf": p.rho_inf, "a": p.a, "rc_rule": p.rc_rule,
        "robust_epsilon": sc.robust.epsilon, "robust_theta": sc.robust.theta, "robust_w": sc.robust.w,
        "control_period": float(dt), "gain_cap_scale": float(s.gain_cap_scale), "leader": sc.leader == agent, "wait_for_feedforward": wait_for_feedforward,
        "use_sim_time": True,
    }


def run_description(sc: Scenario, mode: str) -> dict:
    """What the recorder stores in the bag, so that a bag alone can be re-analyzed."""
    return dict(scenario=sc.name, law=sc.law, mode=mode, rate_hz=sc.rate_hz, duration=sc.duration,
                disturbance_scale=sc.disturbance_scale, frame_seed=sc.frame_seed, n_agents=sc.n, dimension=sc.m)


def recorder_parameters(sc: Scenario, mode: str, bag_dir: Path, markers: bool = False) -> dict:
    import json

    expect = [topics.cmd_vel(i) for i in range(1, sc.n + 1)] + [topics.edges(i) for i in range(1, sc.n + 1)]
    expect += recorded_viewer_topics(markers)
    expect.append(topics.DIAGNOSTICS)
    if sc.leader is not None:
        expect.append(topics.feedforward(sc.leader))
    world = [topics.CLOCK, topics.WORLD_POSES] + [topics.neighbors(i) for i in range(1, sc.n + 1)]
    from ppc_formation_msgs_py.convert import time_to_ns

    return {"output": str(bag_dir), "expect_topics": expect, "world_topics": world,
            "end_stamp_ns": time_to_ns(sc.steps / sc.rate_hz), "scenario": str(Path(sc.source).resolve()),
            "run": json.dumps(run_description(sc, mode)), "use_sim_time": True}


def write_parameters(sc: Scenario, mode: str, out: Path, world_output: Path, extra_subscribers: int = 0,
                     record_to: Path | None = None, markers: bool = False, foxglove_port: int | None = None) -> Path:
    params = {
        "/world": {"ros__parameters": {
            "scenario": str(Path(sc.source).resolve()), "mode": mode, "rate_hz": float(sc.rate_hz),
            "duration": float(sc.duration), "disturbance_scale": float(sc.disturbance_scale),
            "frame_seed": -1 if sc.frame_seed is None else int(sc.frame_seed), "output": str(world_output),
            "extra_subscribers": int(extra_subscribers) + int(record_to is not None) + int(foxglove_port is not None),
            "pose_subscribers": int(markers), "law": sc.law,
            # a recorder's log_time is its sim clock at receipt: /clock every step keeps it exact
            "clock_rate_hz": 0.0 if record_to is not None else 100.0}},
    }
    if record_to is not None:
        params["/recorder"] = {"ros__parameters": recorder_parameters(sc, mode, record_to, markers)}
    params.update(viewer_parameters(sc, markers, foxglove_port))
    if sc.leader is not None:
        params["/leader"] = {"ros__parameters": {"scenario": str(Path(sc.source).resolve()), "use_sim_time": True,
                                                 "teleop": mode == "realtime"}}
    for i in range(1, sc.n + 1):
        params[f"{topics.agent_namespace(i)}/agent"] = {"ros__parameters": agent_parameters(
            sc, i, sc.law, sc.dt, wait_for_feedforward=(mode == "lockstep"))}
    path = out / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def _start(name, module, ros_args, env, logs: Path, stdout=None, script: Path | None = None) -> Proc:
    """Start `python -m module --ros-args ...` (or `python script ...`) in its own session."""
    log = logs / f"{name}.log"
    fh = open(log, "w")
    cmd = [*([sys.executable, str(script)] if script else node_command(module)), "--ros-args", *ros_args]
    popen = subprocess.Popen(cmd, env=env, stdout=stdout if stdout is not None else fh, stderr=fh,
                             stdin=subprocess.DEVNULL, start_new_session=True)
    fh.close()
    return Proc(name, popen, log)


def stop_all(procs: list[Proc], report) -> None:
    """SIGINT every live process; after a grace period SIGTERM, then SIGKILL. Report escalations."""
    live = [p for p in procs if p.returncode is None]
    for sig, grace, label in ((signal.SIGINT, SIGINT_GRACE_S, None), (signal.SIGTERM, SIGTERM_GRACE_S, "SIGTERM"),
                              (signal.SIGKILL, 5.0, "SIGKILL")):
        if not live:
            return
        if sig == signal.SIGKILL:  # first ask for every stack, for the log (nodes/spin.py)
            for p in live:
                _signal(p, signal.SIGUSR1)
            time.sleep(0.5)
        for p in live:
            if label:
                p.killed_with = label
            p.asked_to_stop = True
            _signal(p, sig)
        deadline = time.monotonic() + grace
        while live and time.monotonic() < deadline:
            live = [p for p in live if p.returncode is None]
            time.sleep(0.02)
        if label and (escalated := [p for p in procs if p.killed_with == label]):
            report(f"had to send {label} to: {', '.join(p.name for p in escalated)}")


def _signal(p: Proc, sig) -> None:
    try:
        os.killpg(p.popen.pid, sig)
    except ProcessLookupError:
        pass


def _tail(path: Path, lines: int = 8) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def run_formation(sc: Scenario, mode: str, out: Path, plots: bool = True, extra_processes=(),
                  timeout_s: float | None = None, report=print, record: bool = False,
                  foxglove_port: int | None = None) -> RunResult:
    """Run the multi-process system. `extra_processes` are callables (env, logs) -> Proc started
    with the nodes: recorders or probes that subscribe to every world topic (/clock,
    /world/poses and every /agent_<i>/neighbors); the world holds back the first step until
    they are matched. With `record`, a recorder node writes every topic to DIR/bag/. With
    `record` or `foxglove_port`, the markers node draws the formation on /formation/markers;
    `foxglove_port` streams every topic over the Foxglove WebSocket protocol (viewers.py)."""
    markers = record or foxglove_port is not None
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    world_out = out / "world.npz"
    if world_out.exists():
        world_out.unlink()
    result = RunResult(exit_code=0)

    def say(msg):
        result.messages.append(msg)
        report(msg)

    for line in analyze(sc).lines():
        say(line)
    with unique_domain() as domain:
        env = isolated_env(domain)
        bag_dir = out / "bag"
        if record and bag_dir.exists():
            import shutil

            shutil.rmtree(bag_dir)
        params = write_parameters(sc, mode, out, world_out, len(extra_processes), bag_dir if record else None,
                                  markers, foxglove_port)
        common = ["--params-file", str(params)]
        procs = []
        interrupted = False
        t0 = time.monotonic()
        try:
            for i in range(1, sc.n + 1):
                procs.append(_start(f"agent_{i}", "ppc_formation_ros.nodes.agent",
                                    ["-r", f"__ns:={topics.agent_namespace(i)}", *common], env, logs))
            if sc.leader is not None:
                procs.append(_start("leader", "ppc_formation_ros.nodes.leader", common, env, logs))
            for factory in extra_processes:
                procs.append(factory(env, logs))
            procs += start_viewers(_start, common, env, logs, markers, foxglove_port)
            recorder = None
            if record:
                recorder = _start("recorder", "ppc_formation_ros.nodes.recorder", common, env, logs)
                procs.append(recorder)
            world = _start("world", "ppc_formation_ros.nodes.world", common, env, logs, stdout=sys.stdout)
            procs.append(world)
            say(f"started {len(procs)} processes on ROS_DOMAIN_ID {domain} ({mode}, {sc.rate_hz:g} Hz, "
                f"{sc.duration:g} s); logs in {logs}")
            limit = timeout_s if timeout_s is not None else 120.0 + 20.0 * sc.duration * max(1.0, sc.rate_hz / 1000.0)
            while world.returncode is None:
                early = [p for p in procs if p is not world and p.returncode is not None and p.returncode != 0]
                if early:
                    for p in early:
                        say(f"{p.name} exited early with code {p.returncode}:\n{_tail(p.log)}")
                    result.exit_code = 1
                    break
                if time.monotonic() - t0 > limit:
                    say(f"the run did not finish within {limit:g} s")
                    result.exit_code = 1
                    break
                time.sleep(0.05)
            if recorder is not None and world.returncode == 0:
                deadline = time.monotonic() + 60.0  # the recorder drains its queues and stops by itself
                while recorder.returncode is None and time.monotonic() < deadline:
                    time.sleep(0.05)
        except KeyboardInterrupt:
            interrupted = True
            say("interrupted: stopping every process")
        finally:
            stop_all(procs, say)
        for p in procs:
            code = p.returncode
            if p.killed_with is None and code not in (0, None) and not (p.asked_to_stop and code in (-2, 130)):
                if result.exit_code == 0 or p.name == "world":
                    say(f"{p.name} failed with exit code {code}:\n{_tail(p.log)}")
                result.exit_code = 1
            # a process that needed SIGTERM/SIGKILL after the run ended is reported by stop_all;
            # the run's data is complete, so that alone does not fail it
    if interrupted:
        result.exit_code = 130
    if result.exit_code == 0 and world_out.exists():
        result.summary = s = write_live_run(sc, world_out, out, plots)
        if s["funnel_exit_events"]:
            say(f"funnel: {s['funnel_exit_events']} exit events; {s['funnel_violation_samples']} of {s['steps'] + 1} "
                f"samples had an edge outside its bounds (min margin {s['min_funnel_margin']:.3g}); the agents "
                f"reported each exit on /diagnostics and in their logs")
    elif result.exit_code == 0:
        say("the world finished without writing its output")
        result.exit_code = 1
    return result


def write_live_run(sc: Scenario, world_npz: Path, out: Path, plots: bool) -> dict:
    """summary.json and trajectory.npz from the world's ground truth, as the offline simulator
    writes them (the same `make_trajectory` and `summarize`)."""
    z = np.load(world_npz)
    meta = dict(scenario=sc.name, controller=sc.law, method="sampled", rate_hz=sc.rate_hz,
                duration_s=sc.duration, n_agents=sc.n, dimension=sc.m, disturbance_scale=sc.disturbance_scale,
                steps=int(z["steps"]), wall_time_s=float(z["wall_time_s"]))
    traj = make_trajectory(sc, z["t"], z["q"], meta)
    extra = {}
    if str(z["mode"]) == "realtime":
        lat = z["latency_s"][:-1].ravel() * 1e3
        lat = lat[np.isfinite(lat)]
        extra = dict(latency_p50_ms=float(np.percentile(lat, 50)) if lat.size else None,
                     latency_p99_ms=float(np.percentile(lat, 99)) if lat.size else None)
    return write_run(traj, out, extra=extra, plots=plots)
