"""The world-simulator node: it owns the truth (positions, frame rotations, disturbances, clock).

Each control step k it publishes /world/poses (positions and frame rotations) and every agent's
measurement R_i^T (q_j - q_i) on /agent_<i>/neighbors, stamped t_k, and /clock = t_k at
clock_rate_hz of sim time (every step if 0), as `ros2 bag play --clock` does. It turns
each local command back into world motion by stepping the scenario's plant (core/plant.py, or
MuJoCo: plants.make_plant) as the offline `sampled` method does (docs/conventions.md "Step
semantics"). A unicycle's q_i is its point xi_i, its frame R(theta_i) turns with it, its
command is its twist (v, omega), which the drivers' limits bound (core/robots.driver_limit),
and its pose is its body with its heading (docs/robots.md "Through ROS").

The lab interface (`interface` lab) publishes instead each robot's pose on /<robot>/pose and
takes its /<robot>/cmd_vel, as robots and a motion capture do: the pose bridges beside the
agents measure for them (nodes/pose_bridge.py). It has no /diagnostics of its own.

Modes:
- lockstep: step k+1 starts only once every agent's command stamped t_k has arrived, so the
  run is deterministic whatever the load, and runs as fast as the machine allows;
- realtime: a wall-clock timer at rate_hz; each step holds the latest command of each agent
  (zero-order hold) and the node measures each measurement -> command latency.

At the end it writes `output` (npz: t, q, rotations, wall time, latencies, stale steps) and
exits 0. In real time the run's time ends with the last step, but the world first lets the
channel deliver the measurements it still holds (a modelled delay of a period or more holds
the last ones past the last tick), and waits up to `command_timeout` after the last of them for
the agents' answers, only to measure their latency (`_end_of_run`). Stopped before the end
(SIGINT, a failed agent), it writes the steps done so far, marked partial, so that the launcher
can still write the run's summary and trajectory.

Faults (docs/reliability.md): every command is validated (ppc_formation_msgs_py.raw) and an
invalid one is dropped and counted, never applied. In real time a command older than
`command_timeout` is not applied: that robot's velocity is zero (the disturbance still acts)
and the steps are counted per agent. In lockstep the world waits for every agent; an agent
whose process was restarted gets the current step's measurement again once its links are
matched, so a crash and restart leaves the trajectory unchanged. With `on_agent_loss` =
`zero`, an agent that has not answered for `agent_loss_timeout` s is taken as stopped: its
velocity is zero from then on and the others go on. Step 0 ends the start-up handshake, so its
waits are `start_timeout` (docs/conventions.md).
"""
from __future__ import annotations

import heapq
import os
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray, PoseStamped, Twist, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2

from ppc_formation_msgs_py import convert, frames, qos, raw, topics

from ..core.channel import Channel, newest_arrived
from ..core.loop import DelayProfile, LoopWatch
from ..core.metrics import DomainCheck, left_domain
from ..core.errors import ScenarioError
from ..core.feasibility import analyze
from ..core.rotations import draw_rotations
from ..core.scenario import load_scenario
from ..core import robots as rb
from ..core.simulate import FunnelExit, PeriodIntegrals, sample_time, subsample_every
from ..plants import make_plant
from .base import PPCNode
from .params import Param, declare_table, reject_changes
from .spin import NodeFailed, exit_process, run_node
from .trust import FOREIGN, PENDING, TRUSTED, WriterTrust
from .warmup import WarmUp

MODES = ("lockstep", "realtime")
INTERFACES = ("ours", "lab")
REJOIN_CHECK_S = 0.25  # lockstep: a step waited for this long is checked for a restarted agent
LOSS_POLICIES = ("wait", "zero")
DELIVERY_POLL_S = 0.0005  # real time with a modelled delay: how often held messages are checked
#: s the final wait for acknowledgements gives, in all, the measurements of agents whose process
#: died: two of the longest heartbeat periods on one machine (launcher/discovery.loopback_heartbeat_ns)
SILENT_ACK_WAIT_S = 2.0


def _timeout_hint(server: bool) -> str:
    """The likely cause and the fix of a start timeout, for the run's kind of discovery. With a
    Discovery Server: more processes than the machine could discover (103 on 2 cores, 100 agents
    one process each and recorded, never matched; the server dropped 2 000 datagrams a second)."""
    cause, fix = (("more processes than this machine's Discovery Server could serve (its socket's drops: "
                   "`ss -uampn`)", "fewer processes (--agents-per-process K)") if server else
                  ("LOCALHOST discovery past 32 processes", "run with --discovery server (or --agents-per-process K)"))
    return (f"Likely cause: a process that did not start (see its log in DIR/logs/), or {cause}. Fix: {fix}, "
            f"or raise start_timeout on a slow machine")


PARAMETERS = (
    Param("scenario", "", "scenario YAML file (config/README.md)"),
    Param("mode", "lockstep", f"one of {', '.join(MODES)}"),
    Param("rate_hz", 0.0, "control rate in Hz (0: the scenario's)", min_value=0.0),
    Param("duration", 0.0, "simulated seconds (0: the scenario's)", min_value=0.0),
    Param("disturbance_scale", -1.0, "disturbance scale (< 0: the scenario's)"),
    Param("frame_seed", -1, "frame rotations: -1 identity, else the seed of uniform rotations"),
    Param("output", "", "npz file written at the end (empty: none)"),
    Param("start_timeout", 60.0, "s to wait for every endpoint to match"),
    Param("step_timeout", 20.0, "lockstep: s without progress before failing (step 0, the end of the "
          "start-up handshake: start_timeout)"),
    Param("clock_rate_hz", 100.0, "sim-time rate of /clock (0: every step), like `ros2 bag play --clock HZ`",
          min_value=0.0),
    Param("progress_period", 2.0, "s between progress lines (0: none)"),
    Param("extra_subscribers", 0, "nodes besides the agents and the leader (a recorder) that subscribe to "
          "every world topic; the first step waits for them", min_value=0),
    Param("ready_publishers", 0, "recorders that announce on /recorder/ready that they hear every world "
          "topic; the first step waits for them", min_value=0),
    Param("pose_subscribers", 0, "tools that subscribe to /world/poses only (the markers node); the first "
          "step waits for them too", min_value=0),
    Param("law", "", "the agents' law, for the feasibility report (empty: the scenario's)"),
    Param("feasibility_report", True, "log the feasibility report at start-up (the launcher prints it "
          "itself and turns this off)"),
    Param("command_timeout", -1.0, "real time: s after which a robot's last command is stale and its "
          "velocity zero (< 0: 3 control periods)"),
    Param("on_agent_loss", "wait", "lockstep: 'wait' for an agent that stopped answering (it may be "
          "restarted), or 'zero' its velocity after agent_loss_timeout and go on"),
    Param("agent_loss_timeout", 2.0, "lockstep, on_agent_loss 'zero': s (wall) without an answer before an "
          "agent is taken as stopped (step 0: start_timeout)", min_value=0.0),
    Param("channel_delay_s", -1.0, "modelled one-way delay of each measurement and command (< 0: the "
          "scenario's channel)"),
    Param("channel_jitter_s", -1.0, "its seeded uniform jitter, +- s (< 0: the scenario's)"),
    Param("channel_seed", -1, "seed of the jitter (< 0: the scenario's)"),
    Param("delay_bound_s", -1.0, "the aware law's declared delay bound, for the feasibility report (< 0: "
          "the scenario's)"),
    Param("tolerated_delay_times", [0.0], "real time: the times (s) from which tolerated_delay_steps hold"),
    Param("tolerated_delay_steps", [-1], "real time: the largest loop delay in periods the law holds from each "
          "of tolerated_delay_times on (core/feasibility.tolerated_delay_profile); commands older than that on "
          "more than 10 % of a window's steps (core/loop.py) lose the loop: the robots stop and the run exits 3 (< 0: not watched)"),
    Param("warmup_s", 0.0, "real time: s of warm-up before the first step, measuring the loop with zero "
          "commands (0: none)", min_value=0.0),
    Param("force", False, "real time: run even if the warm-up finds the rate not sustainable"),
    Param("robot_model", "", "the robot model (empty: the scenario's robot.model; docs/robots.md)"),
    Param("projection_distance", 0.0, "a unicycle's projection distance d, m (0: the scenario's)", min_value=0.0),
    Param("plant", "", "kinematic or mujoco (empty: the scenario's plant)"),
    Param("interface", "ours", f"one of {', '.join(INTERFACES)}: our topics, or the lab's (a pose per robot, "
          "its cmd_vel; docs/robots.md)"),
    Param("stamped_cmd_vel", True, "lab interface: /<robot>/cmd_vel is TwistStamped (else Twist), as Nav2's "
          "enable_stamped_cmd_vel"),
    Param("command_writers", [""], "lab interface: the node that may write each robot's cmd_vel, in agent order "
          "(empty: /agent_<i>/pose_bridge)"),
    Param("lost_tracking", [""], "lab interface: ROBOT@T, the motion capture loses ROBOT from sim time T s on "
          "(its pose is no longer published)"),
)
SILENT_S = 0.05  # real time: an agent that sent nothing for this long (or 3 periods) is gone, not late
STARVED = " (every agent was silent on some of them, then answered again: the loop was starved)"
#: exit codes of the world (the launcher's, too: docs/conventions.md "Exit codes")
EXIT_BAD_INPUT, EXIT_LOOP_LOST = 2, 3


class WorldNode(PPCNode):
    def __init__(self, **kwargs):
        super().__init__("world", diagnostics=False, **kwargs)
        p = declare_table(self, PARAMETERS)
        reject_changes(self)
        if p.interface not in INTERFACES:
            raise NodeFailed(f"interface: must be one of {list(INTERFACES)}, got {p.interface!r}", code=2)
        self.lab = p.interface == "lab"
        if not self.lab:  # the lab's world is robots and a motion capture: it publishes poses only
            self.publish_diagnostics()
        self.mode, self.output, self.on_loss = p.mode, p.output, p.on_agent_loss
        self.start_timeout, self.step_timeout, self.loss_timeout = p.start_timeout, p.step_timeout, p.agent_loss_timeout
        self.progress_period = p.progress_period
        self.extra_subs, self.ready_pubs, self.pose_subs = p.extra_subscribers, p.ready_publishers, p.pose_subscribers
        if self.mode not in MODES:
            raise NodeFailed(f"mode: must be one of {list(MODES)}, got {self.mode!r}", code=2)
        if self.on_loss not in LOSS_POLICIES:
            raise NodeFailed(f"on_agent_loss: must be one of {list(LOSS_POLICIES)}, got {self.on_loss!r}", code=2)
        self.tolerated = DelayProfile(p.tolerated_delay_times, p.tolerated_delay_steps)
        self.warmup_s, self.force = p.warmup_s, p.force
        self.sc = sc = self._scenario(p)
        self._init_truth(sc, p.clock_rate_hz)
        self._init_commands(sc, p.command_timeout)
        if self.lab:
            self._init_lab(sc, p)
        else:
            self._init_endpoints(sc)
        self._init_command_topics(sc, p)
        self._init_timers()
        for line in analyze(sc, sc.rate_hz, p.law or None, mode=self.mode).lines() if p.feasibility_report else ():
            self.get_logger().info(line)
        self.get_logger().info(
            f"{sc.name}: n = {sc.n}, {sc.m}D, {self.mode} at {sc.rate_hz:g} Hz for {sc.duration:g} s "
            f"({self.n_steps} steps), frames {'identity' if sc.frame_seed is None else f'seed {sc.frame_seed}'}, "
            f"disturbance x{sc.disturbance_scale:g}, {sc.robot.model} robots on the {sc.plant} plant"
            f"{', the lab interface' if self.lab else ''}")

    def _scenario(self, p):
        """The scenario with the launcher's overrides; NodeFailed (exit 2) if it is bad."""
        try:
            sc = load_scenario(p.scenario)
            sc = sc.with_overrides(method="sampled", rate_hz=p.rate_hz or None, duration=p.duration or None,
                                   disturbance_scale=p.disturbance_scale if p.disturbance_scale >= 0 else None,
                                   frame_seed=p.frame_seed if p.frame_seed >= 0 else None)
            ch = sc.channel
            sc = sc.with_overrides(
                channel=Channel(delay_s=p.channel_delay_s if p.channel_delay_s >= 0 else ch.delay_s,
                                jitter_s=p.channel_jitter_s if p.channel_jitter_s >= 0 else ch.jitter_s,
                                seed=p.channel_seed if p.channel_seed >= 0 else ch.seed),
                delay_bound_s=p.delay_bound_s if p.delay_bound_s >= 0 else None,
                robot_model=p.robot_model or None, projection_distance=p.projection_distance or None,
                plant=p.plant or None)
            if self.lab and not (sc.channel.zero and sc.leader is None):
                raise ScenarioError("interface", "the lab interface takes no modelled channel delay and no leader")
            self._init_channel(sc)
            self.plant = make_plant(sc)
        except ScenarioError as err:
            raise NodeFailed(str(err), code=2) from None
        return sc

    def _init_truth(self, sc, clock_rate: float) -> None:
        """The frames, the disturbance, the time grid and the states q(t_k)."""
        n, m = sc.n, sc.m
        self.rotations = draw_rotations(n, m, sc.frame_seed)
        self.quaternions = [convert.rotation_to_quaternion(r) for r in self.rotations]
        self.disturbance = sc.scaled_disturbance()
        self.neighbors = [sc.formation.neighbors(i) for i in range(1, n + 1)]
        # every agent's measurements at once: rows of (owner, neighbour), owner by owner
        self._owner = np.concatenate([np.full(len(nb), i) for i, nb in enumerate(self.neighbors)]).astype(np.intp)
        self._other = np.concatenate([np.asarray(nb, dtype=np.intp) - 1 for nb in self.neighbors])
        self._slices = np.cumsum([0] + [len(nb) for nb in self.neighbors]).tolist()
        self._rot_owner = self.rotations[self._owner]
        self.n_steps = sc.steps
        self.q = np.empty((self.n_steps + 1, n, m))  # the law's points (a unicycle's xi)
        self.robot, self.unicycle = sc.robot, sc.robot.unicycle
        self.heading = np.empty((self.n_steps + 1, n)) if self.unicycle else None
        self.body = np.empty((self.n_steps + 1, n, m)) if self.unicycle else self.q
        self.state = self.plant.initial_state(sc.initial_pose())
        self._take_pose(0)
        self.saturated = np.zeros(n, dtype=np.int64)  # commands at the robot's limits, per agent
        self.over_limit = np.zeros(n, dtype=np.int64)  # commands beyond them (a fault), per agent
        self.t = np.array([sample_time(k, sc.rate_hz) for k in range(self.n_steps + 1)])
        self.delta = PeriodIntegrals(self.disturbance, self.t)  # each period's disturbance integral
        self.ns = [convert.time_to_ns(tk) for tk in self.t]
        self.clock_every = subsample_every(sc.rate_hz, clock_rate)
        self.k = 0

    def _init_commands(self, sc, cmd_timeout: float) -> None:
        """The commands held, and what the world counts about them."""
        n, m = sc.n, sc.m
        self.u_local = np.zeros((n, m))  # latest command of each agent, in its own frame
        self.received = np.zeros(n, dtype=bool)
        self.n_received = 0  # lockstep: how many of `received` are set (a count, not a numpy call per command)
        self.gone = np.zeros(n, dtype=bool)  # on_agent_loss 'zero': taken as stopped
        self.n_gone = 0
        self.cmd_step = np.full(n, -1)  # real time: the step each held command answers
        self.last_cmd_wall = np.full(n, np.inf)  # real time: when each agent's newest command came (perf_counter)
        self.cmd_timeout_steps = (3 if cmd_timeout < 0 else cmd_timeout * sc.rate_hz)
        self._released_at = None  # real time: when the last measurement went out (_end_of_run)
        self.stale = np.zeros(n, dtype=bool)
        self.stale_steps = np.zeros(n, dtype=np.int64)
        # real time: zero commands repeating the step held, an agent's "no fresh measurement" (its
        # stale-measurement rule stamps them with the newest measurement it has): not invalid
        self.repeated_zeros = [0] * n
        self._links = None  # lockstep: each agent's endpoint GIDs now, to notice a restarted one
        self._start_links = None  # each agent's endpoint GIDs at the start
        self.foreign = np.zeros(n, dtype=bool)  # commands from a topic with a foreign writer: robot held
        self.pending = np.zeros(n, dtype=bool)  # a new writer not resolved yet: its commands wait
        self._held_cmd = [None] * n  # lockstep: the latest command that came while pending
        self.untrusted_steps = np.zeros(n, dtype=np.int64)
        self.watch = LoopWatch(n, sc.rate_hz) if self.mode == "realtime" and self.tolerated.watched else None
        self._silent_s = max(3 * sc.dt, SILENT_S)
        self._silent = np.zeros(n, dtype=bool)  # agents silent for _silent_s (_watch_loop)
        self._silent_joined = np.zeros(n, dtype=np.int64)  # their topic's writers joined when they fell silent
        self._domain = DomainCheck(sc)
        self.loop_lost_at = None
        self.warmup = None
        self.sent_wall = np.full(self.n_steps + 1, np.nan)
        self.latency = np.full((self.n_steps + 1, n), np.nan)
        self.started = False
        self.wall_start = self.wall_end = None

    def _init_endpoints(self, sc) -> None:
        """Our interface: /world/poses and each agent's measurements."""
        n, m = sc.n, sc.m
        self.clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, qos.CLOCK)
        self.poses_pub = self.create_publisher(PoseArray, topics.WORLD_POSES, qos.STATE)
        self.poses_codec = raw.PosesCodec(frames.WORLD, self.quaternions)
        self.meas_pubs = [self.create_publisher(PointCloud2, topics.neighbors(i), qos.CONTROL)
                          for i in range(1, n + 1)]
        self.meas_codecs = [raw.NeighborsCodec(frames.agent_frame(i), self.neighbors[i - 1], m)
                            for i in range(1, n + 1)]

    def _init_lab(self, sc, p) -> None:
        """The lab's interface: a PoseStamped per robot, as a motion capture publishes it, and
        robots that take only their cmd_vel; `lost_tracking` robots' poses stop at their time."""
        self.clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, qos.CLOCK)
        self.pose_pubs = [self.create_publisher(PoseStamped, topics.robot_pose(name), qos.CONTROL) for name in sc.names]
        self.pose_codec = raw.PoseStampedCodec(frames.WORLD)
        self.meas_pubs = self.pose_pubs  # what each robot's readers wait on (start-up, the end)
        self.lost_from = np.full(sc.n, np.inf)
        for item in filter(None, p.lost_tracking):
            name, _, at = item.partition("@")
            try:
                self.lost_from[sc.names.index(name)] = float(at)
            except ValueError:
                raise NodeFailed(f"lost_tracking: {item!r} is not ROBOT@T with ROBOT one of {list(sc.names)}",
                                 code=2) from None

    def _publish_lab_poses(self, k: int, ns: int | None = None, robots=None) -> None:
        """Step k's pose (stamped `ns`, else t_k) of every robot (of `robots`) the motion capture
        still tracks: p_i, and as orientation the heading (unicycle) or the frame R_i."""
        ns, t, body = self.ns[k] if ns is None else ns, self.t[k], self.body[k].tolist()
        quats = self._quaternions(k)
        quats = quats.tolist() if quats is not None else self.quaternions
        for a in range(self.sc.n) if robots is None else robots:
            if t < self.lost_from[a]:
                self.pose_pubs[a].publish(self.pose_codec.encode(ns, body[a], quats[a]))

    def _init_command_topics(self, sc, p) -> None:
        """Each robot's command topic, how its messages decode, and the one node that may write it
        (nodes/trust.py): agent i on /agent_<i>/cmd_vel, or its pose bridge on /<robot>/cmd_vel."""
        n, ids = sc.n, range(1, sc.n + 1)
        if self.lab:
            self.cmd_topics = [topics.robot_cmd_vel(name) for name in sc.names]
            given = list(p.command_writers) + [""] * n
            writers = [given[i - 1] or topics.node_of_agent(i, topics.POSE_BRIDGE) for i in ids]
            self._lab_codec = raw.TwistValuesCodec(frames.BASE_LINK, p.stamped_cmd_vel)
            self._decode = [self._lab_decode] * n
            msg_type = TwistStamped if p.stamped_cmd_vel else Twist
        else:
            self.cmd_topics = [topics.cmd_vel(i) for i in ids]
            writers = [topics.node_of_agent(i) for i in ids]
            self._decode = [raw.command_codec(frames.agent_frame(i), sc.m, self.unicycle).decode for i in ids]
            msg_type = TwistStamped
        self.trust = [WriterTrust(self, topic, {writer}, on_change=lambda state, a=a: self._on_trust(a, state))
                      for a, (topic, writer) in enumerate(zip(self.cmd_topics, writers))]
        self.cmd_subs = [self.create_subscription(msg_type, topic, lambda data, a=a: self._on_cmd(a + 1, data),
                                                  qos.CONTROL, raw=True, event_callbacks=self.trust[a].callbacks)
                         for a, topic in enumerate(self.cmd_topics)]
        for trust, sub in zip(self.trust, self.cmd_subs):
            trust.attach(sub)

    def _lab_decode(self, data: bytes) -> tuple[int, tuple]:
        """A robot's cmd_vel in its body frame: (v, omega) of a unicycle, linear[:m] of a point; an
        unstamped Twist answers the current step."""
        ns, values = self._lab_codec.decode(data)
        u = raw.unicycle_values(values) if self.unicycle else values[:self.sc.m]
        return (self.ns[min(self.k, self.n_steps)] if ns is None else ns), u

    def _init_timers(self) -> None:
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)  # the world is the clock: its timers are wall time
        self._t_created = time.monotonic()
        self._last_progress_wall = None
        self._last_step_change = None  # when the current step was sent (both timeouts count from it)
        self._start_timer = self.create_timer(0.02, self._check_matched, clock=self._steady)
        self._watch = self.create_timer(0.5, self._watchdog, clock=self._steady)
        self._last_wait_check = 0.0
        if self.mode == "lockstep":
            self.create_timer(0.05, self._check_waiting, clock=self._steady)

    # ------------------------------------------------------------------------ channel delay
    def _init_channel(self, sc) -> None:
        """The modelled delay (core/channel.py, docs/conventions.md "Channel delay"). Lockstep:
        whole steps, the offline `sampled` method's own arrays, so it stays an exact oracle;
        real time: each message held for its own delay in wall time."""
        ch = sc.channel
        self.delayed = not ch.zero
        if not self.delayed:
            return
        n = sc.n
        if self.mode == "lockstep":
            meas, cmd = ch.step_delays(sc.rate_hz, sc.steps, n)
            self.meas_src = np.maximum(newest_arrived(meas), 0)  # < 0: the history, q(0) at rest
            self.cmd_src = newest_arrived(cmd)  # < 0: no command yet, velocity zero
            self.u_hist = np.zeros((sc.steps + 1, n, sc.m))
        else:
            self.meas_wait, self.cmd_wait = ch.wall_delays(sc.steps, n)
            self._meas_queue = []  # heap of (release wall time, step, agent, bytes)
            self._cmd_queue = []  # heap of (active wall time, step, agent, world-frame command)
            self._released = np.full(n, -1)
            self.overtaken = 0

    def _deliver(self) -> None:
        """Real time, with delay: publish every measurement whose delay has passed; one that a
        newer measurement overtook is discarded (latest wins, as in the offline model)."""
        now = time.perf_counter()
        q = self._meas_queue
        while q and q[0][0] <= now:
            _, k, a, data = heapq.heappop(q)
            if k < self._released[a]:
                self.overtaken += 1
                continue
            self._released[a] = k
            self.meas_pubs[a].publish(data)
            self._released_at = now

    def _activate_commands(self) -> None:
        """Real time, with delay: a command takes effect once its delay has passed, the newest
        (by the step it answers) winning."""
        now = time.perf_counter()
        q = self._cmd_queue
        while q and q[0][0] <= now:
            _, k, a, u = heapq.heappop(q)
            if k > self.cmd_step[a]:
                self.u_local[a] = u
                self.cmd_step[a] = k

    # ------------------------------------------------------------------------------ start-up
    def _unmatched(self) -> list[str]:
        """Endpoints not matched yet. Each of our publishers must have its matched subscriptions:
        the agent (neighbours), the leader (poses), every sim-time node (clock), plus extras."""
        extra, leader = self.extra_subs, int(self.sc.leader is not None)
        if self.lab:  # a robot's pose: its bridge and its neighbours' bridges
            out = [p.topic_name for i, p in enumerate(self.pose_pubs)
                   if p.get_subscription_count() < 1 + len(self.neighbors[i]) + extra + self.pose_subs]
        else:
            out = [p.topic_name for p in self.meas_pubs if p.get_subscription_count() < 1 + extra]
            if self.poses_pub.get_subscription_count() < leader + extra + self.pose_subs:
                out.append(topics.WORLD_POSES)
        out += [self.cmd_topics[i] for i, s in enumerate(self.cmd_subs) if s.get_publisher_count() < 1]
        if self.clock_pub.get_subscription_count() < self.sc.n + leader + extra:
            out.append(topics.CLOCK)
        if self.ready_pubs and self.count_publishers(topics.RECORDER_READY) < self.ready_pubs:
            out.append(topics.RECORDER_READY)
        if self.sc.leader is not None:
            ff = topics.feedforward(self.sc.leader)
            if self.count_publishers(ff) < 1 or self.count_subscribers(ff) < 1:
                out.append(ff)
        out += [f"{t.topic} (its writers' nodes)" for t in self.trust if t.check() == PENDING]
        return out

    def _check_matched(self) -> None:
        missing = self._unmatched()
        if not missing:
            self._start_timer.cancel()
            self.get_logger().info(f"all endpoints matched after {time.monotonic() - self._t_created:.2f} s; starting")
            # who is who: to notice a restarted agent (lockstep: _check_waiting; at the end: _drain)
            self._start_links = [self._link_ids(a) for a in range(self.sc.n)]
            if self.mode == "lockstep":
                self._links = list(self._start_links)
            if self.mode == "realtime" and self.warmup_s > 0:
                self.warmup = WarmUp(self, self.warmup_s, self._warmed_up)
                return self.warmup.start()
            self._start_run()
        elif time.monotonic() - self._t_created > self.start_timeout:
            shown = ", ".join(missing[:12]) + (f" and {len(missing) - 12} more" if len(missing) > 12 else "")
            self._fail(f"timed out after {self.start_timeout:g} s waiting for endpoints to match: {shown}. "
                       + _timeout_hint(server=bool(os.environ.get("ROS_DISCOVERY_SERVER"))))

    def _warmed_up(self, ok: bool, summary: str) -> None:
        if ok:
            self.get_logger().info(summary)
        elif self.force:
            self.get_logger().warning(f"{summary}; running anyway (--force)")
        else:
            return self._fail(f"{summary}. Run at that rate (--rate), or pass --force to run anyway",
                              code=EXIT_BAD_INPUT)
        self.warmup_line = summary
        self._start_run()

    warmup_line = ""

    def publish_warmup(self, ns: int) -> None:
        """A warm-up measurement of q(0), stamped ns < 0, to every agent (nodes/warmup.py); in the
        lab interface, every robot's pose, which its bridge turns into that measurement."""
        if self.lab:
            return self._publish_lab_poses(0, ns)
        rows = self._measurements(0).tolist()
        sl = self._slices
        for a, (pub, codec) in enumerate(zip(self.meas_pubs, self.meas_codecs)):
            pub.publish(codec.encode(ns, rows[sl[a]:sl[a + 1]]))

    def _start_run(self) -> None:
        self.started = True
        self.received |= self.foreign  # a robot whose command topic has a foreign writer is held
        self.n_received = int(np.count_nonzero(self.received))
        # step 0's wait counts from now, not from this node's start (a long discovery)
        self._last_step_change = time.monotonic()
        self._watch_poses()
        self.wall_start = time.perf_counter()
        self._last_progress_wall = self.wall_start
        self._publish_step(0)
        if self.mode == "realtime":
            self._tick_timer = self.create_timer(self.sc.dt, self._tick, clock=self._steady)
            if self.delayed:
                self.create_timer(DELIVERY_POLL_S, self._deliver, clock=self._steady)

    # ---------------------------------------------------------------------------- trust
    def _on_trust(self, a: int, state: str) -> None:
        """Agent a's command topic changed trust: a foreign writer holds its robot (lockstep goes
        on without it); a pending one holds its commands until resolved (nodes/trust.py)."""
        self.foreign[a], self.pending[a] = state == FOREIGN, state == PENDING
        if self.mode != "lockstep" or not self.started or self.k >= self.n_steps:
            return
        held, self._held_cmd[a] = self._held_cmd[a], None
        if state == FOREIGN and not self.received[a]:
            self.received[a] = True
            self.n_received += 1
            if self.n_received == self.sc.n:
                self._advance()
        elif state == TRUSTED and held is not None:
            self._on_cmd(a + 1, held)

    # ---------------------------------------------------------------------------- stepping
    def _publish_step(self, k: int, measurements: bool = True) -> None:
        ns = self.ns[k]
        if k % self.clock_every == 0 or k == self.n_steps or not measurements:
            self.clock_pub.publish(raw.clock_bytes(ns))
        if self.lab:  # the motion capture: every robot's pose, the measurements are the bridges'
            self._publish_lab_poses(k)
            self.sent_wall[k] = time.perf_counter()
            return
        if self._poses_listened:  # the truth, for tools: only when someone listens
            self.poses_pub.publish(self.poses_codec.encode(ns, self.body[k], self._quaternions(k)))
        self.sent_wall[k] = time.perf_counter()
        if k == self.n_steps or not measurements:
            return
        sl = self._slices
        if self.delayed and self.mode == "lockstep":
            rel = self._measurements_from(self.meas_src[k])
        else:
            rel = self._measurements(k)
        if self.delayed and self.mode == "realtime":
            now = self.sent_wall[k]
            for a, codec in enumerate(self.meas_codecs):
                heapq.heappush(self._meas_queue, (now + self.meas_wait[k, a], k, a, codec.encode(ns, rel[sl[a]:sl[a + 1]])))
            return self._deliver()
        rows = rel.tolist()  # the codecs pack floats: one conversion for every agent
        for a, (pub, codec) in enumerate(zip(self.meas_pubs, self.meas_codecs)):
            pub.publish(codec.encode(ns, rows[sl[a]:sl[a + 1]]))

    def _measurements(self, k: int) -> np.ndarray:
        """Every agent's z_ij = R_i^T (q_j - q_i) at step k, stacked owner by owner (core.rotations'
        local_measurements, for all agents in one product); a unicycle's R_i is R(theta_i(t_k))."""
        q = self.q[k]
        rot = rb.heading_rotations(self.heading[k, self._owner]) if self.unicycle else self._rot_owner
        return np.einsum("ek,ekc->ec", q[self._other] - q[self._owner], rot)

    def _measurements_from(self, src: np.ndarray) -> np.ndarray:
        """The same, agent i's rows taken from the positions of step src[i] (lockstep delay)."""
        s = src[self._owner]
        rot = rb.heading_rotations(self.heading[s, self._owner]) if self.unicycle else self._rot_owner
        return np.einsum("ek,ekc->ec", self.q[s, self._other] - self.q[s, self._owner], rot)

    def _quaternions(self, k: int) -> np.ndarray | None:
        """The orientations of step k's poses that change (a unicycle's heading), else None."""
        return convert.yaw_quaternions(self.heading[k]) if self.unicycle else None

    def _take_pose(self, k: int) -> None:
        """q(t_k) (and a unicycle's heading and body) from the plant's state."""
        pose = self.plant.pose(self.state)
        if self.unicycle:
            self.q[k], self.heading[k] = rb.points(self.robot, pose.p, pose.heading), pose.heading
            self.body[k] = pose.p
        else:
            self.q[k] = pose.p

    def _advance(self) -> None:
        """q_{k+1} from q_k and the held commands; then publish step k+1 (or finish)."""
        k = self.k
        if self.mode == "realtime":
            if self.delayed:
                self._activate_commands()
            self._expire_commands()
        # a unicycle's twists as they came; R_i u_i^i of every point at once
        u = self.u_local.copy() if self.unicycle else np.einsum("aij,aj->ai", self.rotations, self.u_local)
        if self.delayed and self.mode == "lockstep":
            self.u_hist[k] = u  # every agent (but one taken as stopped) answered step k
            c = self.cmd_src[k]
            u = np.where((c >= 0)[:, None], self.u_hist[np.maximum(c, 0), np.arange(self.sc.n)], 0.0)
        held = self.foreign | self.pending
        untrusted = held.any()
        if untrusted:
            self.untrusted_steps += held
            u = np.where(held[:, None], 0.0, u)
        if self.n_gone or (self.mode == "realtime" and self.stale.any()):
            zero = self.gone | self.stale
            u = np.where(zero[:, None], 0.0, u)
            self.stale_steps += zero
        tolerated = self.tolerated.at(self.t[k]) if self.watch is not None else -1
        lost = self._watch_loop(k, held, tolerated) if tolerated >= 0 else None
        if lost is not None:
            u = np.zeros_like(u)  # the robots stop
        if self.unicycle:
            u = self._drive(u, held)
        try:
            self.state = self.plant.step(self.state, self.t[k], self.t[k + 1], u, self.delta[k])
        except FunnelExit as err:  # the physics became unstable (plants/mujoco_plant.py)
            return self._lose_loop(str(err), "plant")
        self._take_pose(k + 1)
        self.k = k + 1
        why = self._overrun_line(lost) if lost is not None else self._outside_domain(self.k)
        if why is not None:
            return self._lose_loop(why, "overrun" if lost is not None else "domain")
        self.received[:] = self.gone | self.foreign
        self.n_received = int(np.count_nonzero(self.received)) if untrusted else self.n_gone
        self._last_step_change = time.monotonic()
        self._publish_step(self.k)
        self._progress()
        if self.k == self.n_steps:
            if self.mode == "realtime":
                self._end_of_run()
            else:
                self._finish_run()

    def _drive(self, vw: np.ndarray, held: np.ndarray) -> np.ndarray:
        """The twists the robots' drivers apply (core/robots.driver_limit): a command beyond the
        limits is scaled to them and counted as a fault; one at them is a saturated step."""
        if not self.robot.limited:
            return vw
        self.saturated += rb.at_limit(self.robot, self.u_local) & ~(held | self.gone | self.stale)
        applied, beyond = rb.driver_limit(self.robot, vw)
        self.over_limit += beyond
        return applied

    # ------------------------------------------------------------------------ the lost loop
    def _watch_loop(self, k: int, held: np.ndarray, tolerated: int):
        """Real time: step k's command ages into the loop watch (core/loop.LoopWatch); the overrun,
        if the loop is lost. A robot held on purpose (stopped, foreign writer) or whose agent has
        not answered yet counts as on time, and so does one whose agent alone has sent nothing
        for SILENT_S: a stalled or dead process, which the stale-command rule and the exit
        policy handle. When every agent watched is silent at once, the machine (or the network)
        may be starving the whole loop, or a process of grouped agents died: those steps are set
        aside, and counted as late for each agent whose process answers again (no new writer on
        its topic)."""
        ignore = held | self.gone | (self.cmd_step < 0)
        silent = ~ignore & (time.perf_counter() - self.last_cmd_wall > self._silent_s)
        whole = bool(silent.any()) and np.array_equal(silent, ~ignore)
        ages = np.where(ignore | (silent & ~whole), 0, k - self.cmd_step)
        lost = self.watch.record(k, ages, tolerated, silent if whole else None)
        for a in np.flatnonzero(silent & ~self._silent):
            self._silent_joined[a] = self.trust[a].joined
        for a in np.flatnonzero(self._silent & ~silent):
            if self.trust[a].joined != self._silent_joined[a]:
                self.watch.forget(a)  # a restarted process: the silence was the dead one's
            else:
                lost = lost or self.watch.resumed(a, k, tolerated)
        self._silent = silent
        return lost

    def _outside_domain(self, k: int) -> str | None:
        """Why q(t_k) has left the law's domain, if it has (core/metrics.left_domain)."""
        if self._domain.inside(self.q[k]):
            return None
        lost = left_domain(self.sc, self.q[k:k + 1])
        return None if lost is None else f"at t = {self.t[k]:.6g} s, {lost[1]}"

    def _overrun_line(self, lost) -> str:
        """The overrun's one line: rate, measured p99 delay, period, the rate this run sustained."""
        rate, period = self.sc.rate_hz, 1e3 / self.sc.rate_hz
        lat = self.latency[:self.k][np.isfinite(self.latency[:self.k])]
        p99 = float(np.percentile(lat, 99)) * 1e3 if lat.size else float("inf")
        held = 1e3 / p99 if p99 > 0 else float("inf")
        return (f"overrun at t = {self.t[lost.step]:.4g} s: at {rate:g} Hz (period {period:.3g} ms) agent {lost.agent}'s "
                f"commands were older than the {lost.tolerated} period(s) the law tolerates on {lost.late_share:.0%} of "
                f"the last {lost.window} steps{STARVED if lost.starved else ''}; measured p99 measurement -> command delay {p99:.3g} ms; this machine "
                f"sustained about {held:.3g} Hz in this run (1 / p99); the robots are stopped")

    def _lose_loop(self, why: str, kind: str) -> None:
        self.loop_lost_at = float(self.t[self.k])
        self.publish_status(DiagnosticStatus.ERROR, f"world/loop/{kind}", why, stamp=convert.ns_to_stamp(self.ns[self.k]),
                            t=self.loop_lost_at)
        self.get_logger().error(why)
        if self.mode == "realtime":
            self._tick_timer.cancel()
        self.wall_end = time.perf_counter()
        self._publish_step(self.k, measurements=False)  # the last state, for the tools; no agent acts on it
        self._write_output()
        self._drain(timeout_s=5.0)
        self._fail(why, code=EXIT_LOOP_LOST)

    def _end_of_run(self) -> None:
        """Real time, after the last step: the run's time is over (its wall time and real-time
        factor end here), but the measurements the modelled channel still holds are delivered,
        and the agents' answers to the last one are waited for, up to command_timeout after it
        went out, only to measure their latency. Before, a delay of a period or more held each
        agent's last measurement back for good: no agent saw the run's last step, and a
        recorder waited 30 s for it (docs/conventions.md "The run's end in real time")."""
        self.wall_end = time.perf_counter()
        self._tick_timer.cancel()
        if not self.delayed:
            self._released_at = self.sent_wall[self.n_steps - 1]
        self._end_timer = self.create_timer(DELIVERY_POLL_S, self._try_finish, clock=self._steady)

    def _try_finish(self) -> None:
        if self.delayed and self._meas_queue:
            return
        answered = not np.isnan(self.latency[self.n_steps - 1]).any()
        if answered or time.perf_counter() - self._released_at > self.cmd_timeout_steps / self.sc.rate_hz:
            self._end_timer.cancel()
            self._finish_run()

    def _expire_commands(self) -> None:
        """Real time: a command answering a step more than command_timeout ago is stale."""
        stale = (self.k - self.cmd_step) > self.cmd_timeout_steps
        for a in np.flatnonzero(stale != self.stale):
            s = bool(stale[a])
            self.publish_status(DiagnosticStatus.WARN if s else DiagnosticStatus.OK, f"world/command/agent_{a + 1}",
                                "stale command: velocity zero" if s else "commands fresh again",
                                stamp=convert.ns_to_stamp(self.ns[self.k]), t=float(self.t[self.k]))
            line = f"t = {self.t[self.k]:.3f} s: agent {a + 1}'s command is " + ("stale: its velocity is zero" if s
                                                                                else "fresh again")
            if s:  # one call site per severity: rclpy refuses a site whose severity changes
                self.get_logger().warning(line)
            else:
                self.get_logger().info(line)
        self.stale = stale

    def _on_cmd(self, agent: int, data: bytes) -> None:
        """A command: validated (stamp and content), and applied only from a trusted topic."""
        a = agent - 1
        try:
            ns, u_local = self._decode[a](data)
            if ns < 0:  # a warm-up answer (nodes/warmup.py): measured, never applied
                if self.warmup is not None and not self.started:
                    self.warmup.answered(a, ns)
                return
            k = self._step_of(ns)
        except raw.Invalid as err:
            return self.drop(self.cmd_topics[a], err)
        if not self.started:
            return
        if self.k >= self.n_steps:
            if self.mode == "realtime" and k < self.n_steps and k > self.cmd_step[a] and np.isnan(self.latency[k, a]):
                self.latency[k, a] = time.perf_counter() - self.sent_wall[k]  # measured only (_end_of_run)
            return
        if self.mode == "realtime":
            return self._realtime_cmd(a, k, u_local)
        if k != self.k:
            reason = "stamp_past" if k < self.k else "stamp_future"
            return self.drop(self.cmd_topics[a], raw.Invalid(reason, f"answers step {k}, the current step is {self.k}"))
        if not self._trusted_cmd(a, data):
            return
        if self.received[a]:
            return self.drop(self.cmd_topics[a], raw.Invalid("stamp_past", f"a second command for step {k}"))
        self.u_local[a] = u_local
        self.received[a] = True
        self.n_received += 1
        if self.n_received == self.sc.n:
            self._advance()

    def _trusted_cmd(self, a: int, data: bytes) -> bool:
        """Whether agent a's command topic is trusted; a command of a pending one is kept for
        when it resolves (lockstep), one of a foreign one dropped."""
        if self.trust[a].still_trusted():
            return True
        if self.pending[a] and self.mode == "lockstep":
            self._held_cmd[a] = data  # used once the writer is known to be the agent's own
            return False
        self.drop(self.cmd_topics[a], raw.Invalid("untrusted", "the topic has a foreign writer"))
        return False

    def _realtime_cmd(self, a: int, k: int, u_local) -> None:
        """Real time: the newest valid command of a trusted topic is held until a newer one."""
        topic = self.cmd_topics[a]
        if k > self.k:
            return self.drop(topic, raw.Invalid("stamp_future", f"answers step {k}, now {self.k}"))
        if k == self.cmd_step[a] and not any(u_local):
            self.repeated_zeros[a] += 1  # its robot's command is held, and goes stale as usual
            return
        if k <= self.cmd_step[a]:
            return self.drop(topic, raw.Invalid("stamp_past", f"answers step {k}, already have {self.cmd_step[a]}"))
        if not self._trusted_cmd(a, b""):
            return
        now = time.perf_counter()
        self.last_cmd_wall[a] = now
        if np.isnan(self.latency[k, a]):
            self.latency[k, a] = now - self.sent_wall[k]
        if self.delayed:
            heapq.heappush(self._cmd_queue, (now + self.cmd_wait[k, a], k, a, u_local))
            return
        self.u_local[a] = u_local
        self.cmd_step[a] = k

    def _step_of(self, ns: int) -> int:
        """The step a stamp names; Invalid unless it is one of this run's sample times."""
        k = int(round(ns / 1e9 * self.sc.rate_hz))
        if not (0 <= k <= self.n_steps and self.ns[k] == ns):
            raise raw.Invalid("stamp_grid", f"stamp {ns} ns is not a sample time of this run")
        return k

    def _check_waiting(self) -> None:
        """Lockstep: an agent process that was restarted gets the current step again once its
        links are matched; with on_agent_loss 'zero', an agent silent for agent_loss_timeout is
        taken as stopped."""
        if not self.started or self.k >= self.n_steps or self.received.all():
            return
        waited = time.monotonic() - self._last_step_change
        now = time.monotonic()
        # a healthy step never waits this long, and a restart takes seconds: asking the graph
        # (two queries per waiting agent) costs milliseconds at n = 50, so not on every tick
        if waited < REJOIN_CHECK_S or now - self._last_wait_check < REJOIN_CHECK_S:
            return
        self._last_wait_check = now
        loss_after = self._wait_limit(self.loss_timeout)
        for a in np.flatnonzero(~self.received):
            now_ids = self._link_ids(a)
            known = self._links[a]
            if now_ids[0] - known[0] and now_ids[1] - known[1]:  # a new process's reader and writer
                self.get_logger().info(f"agent {a + 1} rejoined (new endpoints matched): sending step {self.k} again")
                self._send_again(a)
                self._links[a] = now_ids
            if self.on_loss == "zero" and waited > loss_after and not self.gone[a]:
                self.gone[a] = True
                self.n_gone += 1
                self.publish_status(DiagnosticStatus.WARN, f"world/command/agent_{a + 1}",
                                    "agent stopped answering: velocity zero", stamp=convert.ns_to_stamp(self.ns[self.k]))
                self.get_logger().warning(f"agent {a + 1} has not answered step {self.k} for {waited:.1f} s: "
                                          f"taken as stopped, velocity zero from t = {self.t[self.k]:.3f} s")
        if self.n_gone:
            self.received |= self.gone
            self.n_received = int(np.count_nonzero(self.received))
            if self.n_received == self.sc.n:
                self._advance()

    def _send_again(self, a: int) -> None:
        """Step k's measurement to a restarted agent; in the lab interface, the poses its bridge
        needs (the other bridges take a repeated pose as nothing new)."""
        if self.lab:
            return self._publish_lab_poses(self.k, robots=[a, *(j - 1 for j in self.neighbors[a])])
        rel = (self._measurements_from(self.meas_src[self.k]) if self.delayed
               else self._measurements(self.k))[self._slices[a]:self._slices[a + 1]]
        self.meas_pubs[a].publish(self.meas_codecs[a].encode(self.ns[self.k], rel))

    def _link_ids(self, a: int) -> tuple[frozenset, frozenset]:
        """The endpoints (GIDs) that read agent a's measurements and write its commands: a
        restarted process shows up as new ones (counts alone may not change: the dead
        process's endpoints can vanish before the new ones appear)."""
        subs = self.get_subscriptions_info_by_topic(self.meas_pubs[int(a)].topic_name)
        pubs = self.get_publishers_info_by_topic(self.cmd_topics[int(a)])
        return (frozenset(tuple(i.endpoint_gid) for i in subs), frozenset(tuple(i.endpoint_gid) for i in pubs))

    def _tick(self) -> None:
        if self.k < self.n_steps:
            self._advance()

    # ---------------------------------------------------------------------------- reporting
    def _progress(self) -> None:
        if self.progress_period <= 0:
            return
        now = time.perf_counter()
        if now - self._last_progress_wall >= self.progress_period or self.k == self.n_steps:
            self._last_progress_wall = now
            wall = now - self.wall_start
            print(f"[world] t = {self.t[self.k]:7.3f} / {self.sc.duration:g} s  step {self.k}/{self.n_steps}  "
                  f"real-time factor {self.t[self.k] / wall if wall > 0 else float('nan'):.2f}", flush=True)

    def _watch_poses(self) -> None:
        """Whether /world/poses has a reader. Asked every step, the count cost more than the
        plant step; the leader and a recorder are matched before the first step, and a viewer
        that comes later gets the poses within the watchdog's period."""
        self._poses_listened = not self.lab and self.poses_pub.get_subscription_count() > 0

    _poses_listened = False

    def _wait_limit(self, later: float) -> float:
        """How long the current step may wait (for progress, or before an agent is taken as
        stopped): step 0 ends the start-up handshake, since an agent answers it only once its
        command writer has matched our reader, which a loaded Discovery Server can deliver long
        after our side matched (at n = 100, once, 4 agents had not answered 20 s after step 0),
        so it gets the start timeout; every later step gets `later`."""
        return self.start_timeout if self.k == 0 else later

    def _watchdog(self) -> None:
        if self.started:
            self._watch_poses()
        limit = self._wait_limit(self.step_timeout)
        if (self.started and self.mode == "lockstep" and self.k < self.n_steps
                and time.monotonic() - self._last_step_change > limit):
            missing = [i + 1 for i in range(self.sc.n) if not self.received[i]]
            why = " (their command links may not be up: see their logs)" if self.k == 0 else ""
            self._fail(f"no progress for {limit:g} s at step {self.k}: no command yet from agents {missing}{why}")

    def _finish_run(self) -> None:
        if self.wall_end is None:  # real time: set at the last step (_end_of_run)
            self.wall_end = time.perf_counter()
        self._write_output()
        self.get_logger().info(f"done: {self.n_steps} steps in {self.wall_end - self.wall_start:.3f} s")
        self._drain()
        self._finish(0)

    def _drain(self, timeout_s: float = 30.0) -> None:
        """Before exiting, wait until every subscriber (a recorder that is behind, above all)
        acknowledged everything we published: unacknowledged samples die with our writers. The
        measurements of an agent whose process died are waited for SILENT_ACK_WAIT_S in all:
        that reader never acknowledges, and DDS drops it only at its lease, 20 s after the
        death (the world waited that long after every such run). Those are the agents taken as
        stopped (lockstep), stale at the end or silent to the last measurement (real time: it
        was waited for command_timeout, _try_finish; an agent killed within the run's last
        command_timeout is not stale yet), or replaced by a restarted process (readers of their
        measurements other than those at the start). A live reader taken so still has two
        heartbeats' time to acknowledge."""
        now = time.monotonic()
        deadline, silent_deadline = now + timeout_s, now + SILENT_ACK_WAIT_S
        silent = self.gone | self.stale
        if self.mode == "realtime":
            silent = silent | np.isnan(self.latency[self.n_steps - 1])
        if self._start_links is not None:
            silent = silent | np.array([self._link_ids(a)[0] != self._start_links[a][0] for a in range(self.sc.n)])
        if self.lab:  # a robot's pose is read by its neighbours' bridges too
            silent = silent | np.array([silent[[j - 1 for j in nb]].any() for nb in self.neighbors])
        tools = () if self.lab else ((None, self.poses_pub),)
        for a, pub in ((None, self.clock_pub), *tools, *enumerate(self.meas_pubs)):
            quiet = a is not None and bool(silent[a])
            left = (silent_deadline if quiet else deadline) - time.monotonic()
            if left > 0 and pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                continue
            if quiet:  # a live recorder had two heartbeats' time
                self.get_logger().info(f"{pub.topic_name}: agent {a + 1}'s process stopped; not waiting longer "
                                       f"for its acknowledgements")
                continue
            self.get_logger().warning(f"{pub.topic_name}: not every sample was acknowledged within "
                                      f"{timeout_s:g} s; a slow subscriber may miss the last ones")
            return

    def _write_output(self) -> None:
        """t, q and the figures of the steps done (all of them, unless stopped early: partial)."""
        if not self.output or self._written:
            return
        self._written = True
        k = self.k
        end = self.wall_end or time.perf_counter()
        np.savez(self.output, t=self.t[:k + 1], q=self.q[:k + 1], rotations=self.rotations,
                 wall_time_s=end - self.wall_start if self.wall_start else 0.0, steps=k,
                 partial=k < self.n_steps, stale_command_steps=self.stale_steps,
                 untrusted_steps=self.untrusted_steps,
                 overrun_steps=(self.watch.late_steps if self.watch is not None else np.zeros(self.sc.n, dtype=np.int64)),
                 loop_lost_at=np.nan if self.loop_lost_at is None else self.loop_lost_at, warmup=self.warmup_line,
                 latency_s=self.latency[:k + 1] if self.mode == "realtime" else np.zeros((0, self.sc.n)),
                 mode=self.mode, frame_seed=-1 if self.sc.frame_seed is None else self.sc.frame_seed,
                 plant=self.plant.kind, interface="lab" if self.lab else "ours", **self._robot_output(k))

    _written = False

    def _robot_output(self, k: int) -> dict:
        """A unicycle run's headings of steps 0..k and its per-agent counts of commands at and beyond
        the robots' limits (docs/robots.md)."""
        if not self.unicycle:
            return {}
        return dict(heading=self.heading[:k + 1], saturated_steps=self.saturated, over_limit_commands=self.over_limit,
                    projection_distance=self.robot.projection_distance)

    def on_shutdown(self) -> None:
        if self.started:
            self._write_output()  # stopped early: the steps done so far, marked partial
        super().on_shutdown()

    def stats(self) -> dict:
        return {**super().stats(), "stale_command_steps": self.stale_steps.tolist(),
                "repeated_zero_commands": self.repeated_zeros,
                "foreign_writers": {t.topic: t.most_foreign for t in self.trust if t.most_foreign}}


def main(args=None):
    exit_process(run_node(WorldNode, args))


if __name__ == "__main__":
    main()
