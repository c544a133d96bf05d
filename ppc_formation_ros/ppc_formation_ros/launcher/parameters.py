"""Every node's parameters, from the scenario: written once to DIR/params.yaml, which every
process is given (`--params-file`), so a run's exact configuration is kept with its outputs."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from ppc_formation_msgs_py import topics
from ppc_formation_msgs_py.convert import time_to_ns

from ..core.controller import AgentSpec
from ..core.robots import LIMIT_FIELDS
from ..core.scenario import Scenario
from ..core.simulate import subsample_every, subsample_steps
from .viewers import recorded_viewer_topics, viewer_parameters

#: sim-time rate of /clock (like `ros2 bag play --clock 100`); a recorder needs no more (nodes/recorder.py)
CLOCK_RATE_HZ = 100.0
#: real time: a command or measurement older than this many control periods is stale
STALE_PERIODS = 3
#: real time: the warm-up before the first step (nodes/warmup.py), s
WARMUP_S = 0.25


@dataclass(frozen=True)
class LabSettings:
    """The lab interface (`--interface lab`, docs/robots.md): poses per robot, cmd_vel per robot."""

    stamped: bool = True  # /<robot>/cmd_vel is TwistStamped, else Twist
    lost_tracking: tuple = ()  # ROBOT@T: the motion capture loses ROBOT from sim time T on


#: lockstep: s (wall) a robot's pose may lag the others' of a newer step before its bridge takes it as lost
LAB_POSE_TIMEOUT_LOCKSTEP_S = 0.5
#: real time: at least this long (wall s), and at least LAB_POSE_TIMEOUT_PERIODS control periods
LAB_POSE_TIMEOUT_S = 0.05
LAB_POSE_TIMEOUT_PERIODS = 10


@dataclass(frozen=True)
class LoopSettings:
    """Real time: the warm-up, and the loop delay the world watches and the agents follow."""

    warmup_s: float = 0.0
    force: bool = False  # run even if the warm-up finds the rate not sustainable
    adapt: bool = False  # the agents run the gain cap of their own measured delay (law ppc)
    #: the largest loop delay the law holds from each time on: change points (s) and periods
    tolerated_times: tuple = ()
    tolerated_steps: tuple = ()


def loop_settings(sc: Scenario, mode: str, force: bool = False, adapt: bool = True) -> LoopSettings:
    """The real-time loop's settings (core/feasibility.tolerated_delay_steps); none in lockstep."""
    if mode != "realtime":
        return LoopSettings()
    from ..core.feasibility import tolerated_delay_profile

    adapt = adapt and sc.law == "ppc"
    ts, d = tolerated_delay_profile(sc, adaptive=adapt)
    at = [0, *(np.flatnonzero(np.diff(d)) + 1)]
    return LoopSettings(warmup_s=WARMUP_S, force=force, adapt=adapt, tolerated_times=tuple(float(ts[i]) for i in at),
                        tolerated_steps=tuple(int(d[i]) for i in at))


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
        "control_period": float(dt), "gain_cap_scale": float(s.gain_cap_scale), "leader": sc.leader == agent,
        # the agent's sim time is its own /clock reader (nodes/run_clock.py), not rclpy's TimeSource: a
        # second /clock callback each step
        "wait_for_feedforward": wait_for_feedforward, "use_sim_time": False, **robot_parameters(sc),
    }


def robot_parameters(sc: Scenario) -> dict:
    """The robot model and its limits, as the agent node takes them (0.0: no such limit)."""
    r = sc.robot
    return {"robot_model": r.model, "projection_distance": float(r.projection_distance),
            **{name: float(getattr(r, name) or 0.0) for name in LIMIT_FIELDS}}


def run_description(sc: Scenario, mode: str, interface: str = "ours") -> dict:
    """What the recorder stores in the bag, so that a bag alone can be re-analyzed."""
    return dict(scenario=sc.name, law=sc.law, mode=mode, rate_hz=sc.rate_hz, duration=sc.duration,
                disturbance_scale=sc.disturbance_scale, frame_seed=sc.frame_seed, n_agents=sc.n, dimension=sc.m,
                channel_delay_s=sc.channel.delay_s, channel_jitter_s=sc.channel.jitter_s,
                channel_seed=sc.channel.seed, delay_bound_s=sc.delay_bound_s, robot_model=sc.robot.model,
                projection_distance=sc.robot.projection_distance, plant=sc.plant, interface=interface)


#: the recorder's `stopped_writer_lag`: s of sim time, or steps if more, that a final_stamps topic
#: may lag its last step and still come from a live writer (more: an agent killed under
#: --on-agent-exit stop, whose last message is not waited for)
STOPPED_WRITER_LAG_S = 1.0
STOPPED_WRITER_LAG_STEPS = 5


def recorder_parameters(sc: Scenario, mode: str, bag_dir: Path, markers: bool = False, lab: bool = False) -> dict:
    """The recorder's topics: those of our interface, or the lab's (a pose and a cmd_vel per robot,
    the bridges' measurements; the run ends with /clock, which no lost tracking stops)."""
    ids = range(1, sc.n + 1)
    expect = [topics.cmd_vel(i) for i in ids] + [topics.edges(i) for i in ids]
    expect += recorded_viewer_topics(markers)
    expect.append(topics.DIAGNOSTICS)
    if sc.leader is not None:
        expect.append(topics.feedforward(sc.leader))
    end, last = time_to_ns(sc.steps / sc.rate_hz), time_to_ns((sc.steps - 1) / sc.rate_hz)
    per_agent = [topics.neighbors(i) for i in ids]
    if lab:
        expect += per_agent + [topics.robot_cmd_vel(name) for name in sc.names]
        world = [topics.CLOCK] + [topics.robot_pose(name) for name in sc.names]
        finals = [f"{t}={end}" for t in world]
        finals += [f"{topics.robot_cmd_vel(name)}={last}" for name in sc.names]
    else:
        world = [topics.CLOCK, topics.WORLD_POSES] + per_agent
        finals = [f"{t}={end}" for t in (topics.CLOCK, topics.WORLD_POSES)]
    finals += [f"{t}={last}" for i in ids for t in (topics.neighbors(i), topics.cmd_vel(i), topics.edges(i))]
    # a live writer's newest message is a few steps and the modelled channel's delays behind at most
    lag = max(STOPPED_WRITER_LAG_S, STOPPED_WRITER_LAG_STEPS * sc.dt) + 2.0 * (sc.channel.delay_s + sc.channel.jitter_s)
    return {"output": str(bag_dir), "expect_topics": expect, "world_topics": world, "final_stamps": finals,
            "end_stamp_ns": end, "stopped_writer_lag": float(lag), "scenario": str(Path(sc.source).resolve()),
            "run": json.dumps(run_description(sc, mode, "lab" if lab else "ours")),
            **({"end_topic": topics.CLOCK} if lab else {})}


def clock_rate_hz(mode: str) -> float:
    """The world's /clock rate: every step in real time (the agents' stamp check, nodes/run_clock.py),
    CLOCK_RATE_HZ of sim time in lockstep (0: every step)."""
    return 0.0 if mode == "realtime" else CLOCK_RATE_HZ


def clock_steps(steps: int, rate_hz: float, mode: str = "lockstep") -> list[int]:
    """The steps at which a launched run's world publishes /clock (and always the last)."""
    return subsample_steps(steps, subsample_every(rate_hz, clock_rate_hz(mode)))


def start_timeout(processes: int) -> float:
    """s the world waits for every endpoint: 51 Python processes took over 60 s to start and
    match on 2 loaded cores (seen), so it grows with the run."""
    return 60.0 + 2.0 * processes


def write_parameters(sc: Scenario, mode: str, out: Path, world_output: Path, extra_subscribers: int = 0,
                     record_to: Path | None = None, on_agent_exit: str = "fail", markers: bool = False,
                     foxglove_port: int | None = None, stale_periods: float = STALE_PERIODS,
                     processes: int = 0, loop: LoopSettings = LoopSettings(), lab: LabSettings | None = None) -> Path:
    """DIR/params.yaml: every node's parameters; `lab`: the lab interface's (its pose bridges too)."""
    stats = out / "logs" / "stats"
    # a message the modelled channel holds is late by design, not stale: the timeouts count
    # from when it is due (one hop for a measurement, both for a command)
    worst_delay = sc.channel.delay_s + sc.channel.jitter_s
    world = dict(world_parameters(sc, mode, world_output, loop, processes), **{
        "extra_subscribers": int(extra_subscribers) + int(record_to is not None) + int(foxglove_port is not None),
        # a recorded run's markers draw from what the recorder takes (nodes/recorder.with_markers)
        "pose_subscribers": int(markers and record_to is None), "ready_publishers": int(record_to is not None),
        "command_timeout": stale_periods * sc.dt + 2.0 * worst_delay,
        "on_agent_loss": "zero" if on_agent_exit == "stop" else "wait", "stats_file": str(stats / "world.json")})
    if lab is not None:
        world.update(interface="lab", stamped_cmd_vel=lab.stamped, lost_tracking=list(lab.lost_tracking) or [""])
    params = {"/world": {"ros__parameters": world}}
    if record_to is not None:
        params["/recorder"] = {"ros__parameters": dict(recorder_parameters(sc, mode, record_to, markers, lab is not None),
                                                       stats_file=str(stats / "recorder.json"))}
    params.update(viewer_parameters(sc, markers, foxglove_port, stats, lab is not None))
    if sc.leader is not None:
        params["/leader"] = {"ros__parameters": {"scenario": str(Path(sc.source).resolve()), "use_sim_time": True,
                                                 "rate_hz": float(sc.rate_hz), "stats_file": str(stats / "leader.json"),
                                                 "feedforward_subscribers": 1 + int(record_to is not None),
                                                 "teleop": mode == "realtime"}}
    recorded = record_to is not None
    for i in range(1, sc.n + 1):
        p = dict(agent_parameters(sc, i, sc.law, sc.dt, wait_for_feedforward=(mode == "lockstep")),
                 **run_agent_parameters(sc, mode, i, recorded, stale_periods, loop),
                 state_file=str(out / "state" / f"agent_{i}.json"), stats_file=str(stats / f"agent_{i}.json"))
        params[topics.node_of_agent(i)] = {"ros__parameters": p}
        if lab is not None:
            p["measurement_writers"] = [topics.node_of_agent(i, topics.POSE_BRIDGE), "/world"]  # /world: its /clock
            params[topics.node_of_agent(i, topics.POSE_BRIDGE)] = {"ros__parameters": dict(
                bridge_parameters(sc, i, mode, recorded, lab), stats_file=str(stats / f"pose_bridge_{i}.json"))}
    path = out / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def world_parameters(sc: Scenario, mode: str, world_output: Path, loop: LoopSettings, processes: int) -> dict:
    """The world's parameters that follow from the scenario and the mode."""
    return {
        "scenario": str(Path(sc.source).resolve()), "mode": mode, "rate_hz": float(sc.rate_hz),
        "duration": float(sc.duration), "disturbance_scale": float(sc.disturbance_scale),
        "frame_seed": -1 if sc.frame_seed is None else int(sc.frame_seed), "output": str(world_output),
        "law": sc.law, "feasibility_report": False,  # printed by the launcher
        "clock_rate_hz": clock_rate_hz(mode), "start_timeout": start_timeout(processes or sc.n + 2),
        "channel_delay_s": float(sc.channel.delay_s), "channel_jitter_s": float(sc.channel.jitter_s),
        "channel_seed": int(sc.channel.seed), "delay_bound_s": float(sc.delay_bound_s),
        "tolerated_delay_times": list(loop.tolerated_times) or [0.0],
        "tolerated_delay_steps": list(loop.tolerated_steps) or [-1], "warmup_s": loop.warmup_s, "force": loop.force,
        "robot_model": sc.robot.model, "projection_distance": float(sc.robot.projection_distance), "plant": sc.plant}


def run_agent_parameters(sc: Scenario, mode: str, agent: int, recorded: bool, stale_periods: float,
                         loop: LoopSettings) -> dict:
    """How agent i takes part in this run: its timeouts, readers, end and delay handling."""
    clock_rate = clock_rate_hz(mode)
    # how far a measurement's stamp may lead an agent's sim clock: /clock's period, once more for
    # the race between topics, and a step
    clock_period = max(sc.dt, 1.0 / clock_rate if clock_rate > 0 else 0.0)
    worst_delay = sc.channel.delay_s + sc.channel.jitter_s
    return dict(measurement_timeout=stale_periods * sc.dt + worst_delay if mode == "realtime" else 0.0,
                answer_newest=mode == "realtime",
                stamp_lead=2.0 * clock_period + sc.dt, cmd_subscribers=1 + int(recorded),
                edges_subscribers=int(recorded), final_stamp_ns=time_to_ns((sc.steps - 1) / sc.rate_hz),
                end_stamp_ns=time_to_ns(sc.steps / sc.rate_hz), realtime=mode == "realtime",
                adapt_to_delay=loop.adapt, declared_delay_steps=int(sc.delay_bound_steps),
                tolerated_delay_times=list(loop.tolerated_times) or [0.0],
                tolerated_delay_steps=list(loop.tolerated_steps) or [-1])


def bridge_parameters(sc: Scenario, agent: int, mode: str, recorded: bool, lab: LabSettings) -> dict:
    """Agent i's pose bridge (nodes/pose_bridge.py): its robot, its neighbours' robots, the model."""
    nbrs = sc.formation.neighbors(agent)
    timeout = (LAB_POSE_TIMEOUT_LOCKSTEP_S if mode == "lockstep"
               else max(LAB_POSE_TIMEOUT_S, LAB_POSE_TIMEOUT_PERIODS * sc.dt))
    return {"agent_id": agent, "robot": sc.names[agent - 1], "neighbors": list(nbrs),
            "neighbor_robots": [sc.names[j - 1] for j in nbrs], "dimension": sc.m, "robot_model": sc.robot.model,
            "projection_distance": float(sc.robot.projection_distance), "rate_hz": float(sc.rate_hz),
            "stamped_cmd_vel": lab.stamped, "lockstep": mode == "lockstep", "pose_timeout": timeout,
            "measurement_subscribers": 1 + int(recorded), "cmd_subscribers": 1 + int(recorded),
            "last_stamp_ns": time_to_ns((sc.steps - 1) / sc.rate_hz)}
