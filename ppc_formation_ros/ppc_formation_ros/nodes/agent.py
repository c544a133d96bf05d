"""The agent node: one robot. It sees only its neighbours' relative positions in its own frame.

Subscribes `/agent_<i>/neighbors` (PointCloud2) and, for the leader, `/agent_<i>/feedforward`
(TwistStamped). It publishes `/agent_<i>/cmd_vel` (TwistStamped, stamped with the measurement it
answers), `/agent_<i>/edges` (its view of its edges: error, bounds, margin) and, when an edge
leaves or re-enters its funnel, a DiagnosticArray on `/diagnostics`. The math is the core's
`AgentController`; this node only converts messages.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from sensor_msgs.msg import PointCloud2

from ppc_formation_msgs_py import convert, frames, qos, raw, topics

from ..core import funnel as fn
from ..core import robots as rb
from ..core.controller import AgentController, AgentSpec
from ..core.feasibility import cap_binds_from
from ..core.laws import LAWS, RobustParams
from .base import LINK_POLL_S, PPCNode
from ..core.loop import DelayAdaptation, DelayProfile
from .params import Param, declare_table, reject_changes
from .run_clock import RunClock
from .trust import FOREIGN, PENDING, WriterTrust
from .spin import NodeFailed, exit_process, run_nodes, take_queued

END_ACK_TIMEOUT_S = 30.0  # at the run's end: how long to wait for every reader to be done and gone
#: A stale agent's zero commands: the first at once, then one every this many seconds while it
#: stays stale. Every period (1 ms at 1 kHz), 50 agents of a world too slow for real time sent it
#: more zeros than commands (about 600 each in 500 steps), and taking them slowed the world
#: further: a feedback loop. The world stops a robot whose command is stale by itself
#: (command_timeout); a real base's own watchdog, e.g. ros2_control's diff_drive_controller
#: (cmd_vel_timeout 0.5 s), needs a zero at most this often to stay stopped.
STALE_ZERO_PERIOD_S = 0.1
EDGES_WATCH_S = 0.25  # how often the agent asks whether /agent_<i>/edges has a reader
#: At the run's end, the agent waits for its writers' readers to leave (_end): on their matched
#: events, and by this slow poll for the acknowledgements; a fast poll by 100 agents starved the
#: world's teardown (docs/performance.md).
END_POLL_S = 0.25


SPEC_PARAMETERS = (  # what the agent knows of itself and its neighbours: its AgentSpec
    Param("agent_id", 1, "this agent's id i (1..n)", min_value=1),
    Param("dimension", 2, "space dimension m", min_value=2, max_value=3),
    Param("neighbors", [0], "neighbour ids j, in edge order"),
    Param("distances", [0.0], "desired distances d_ij, one per neighbour"),
    Param("neighbor_safety_radii", [0.0], "r_sj of each neighbour (exchanged at t = 0)"),
    Param("neighbor_sensing_radii", [0.0], "r_cj of each neighbour (exchanged at t = 0)"),
    Param("neighbor_degrees", [0], "number of neighbours of each neighbour (static)"),
    Param("safety_radius", 0.0, "own geometric radius r_si", min_value=0.0),
    Param("sensing_radius", 1.0, "own sensing radius r_ci", min_value=0.0),
    Param("law", "ppc", f"control law: one of {', '.join(LAWS)}"),
    Param("k", 0.3, "gain k_ij of the law", min_value=0.0),
    Param("mu", 0.12, "Algorithm 1: mu", min_value=0.0),
    Param("mu_upper", 0.3, "Algorithm 1: formation robustness constant mu_bar", min_value=0.0),
    Param("mu_lower", 0.3, "Algorithm 1: formation robustness constant mu_underbar", min_value=0.0),
    Param("rho0", 1.0, "rho_ij(0)", min_value=0.0),
    Param("rho_inf", 0.03, "rho_ij(infinity)", min_value=0.0),
    Param("a", 1.0, "convergence rate a_ij of rho_ij", min_value=0.0),
    Param("rc_rule", "algorithm", f"r_cij rule: one of {', '.join(fn.RC_RULES)}"),
    Param("robust_epsilon", 0.01, "robust_conventional: epsilon", min_value=0.0),
    Param("robust_theta", 0.01, "robust_conventional: theta", min_value=0.0),
    Param("robust_w", 1.5, "robust_conventional: adaptation weight w", min_value=0.0),
    Param("control_period", 0.001, "control period dt in s (the sampled-aware law uses it)", min_value=0.0),
    Param("gain_cap_scale", 0.75, "c of the sampled-data-aware law's gain cap (static, from the target "
          "formation: docs/sampled_data_law.md)", min_value=0.0),
)
PARAMETERS = (  # how the agent takes part in the run
    Param("leader", False, "this agent receives n v_d on feedforward and adds it"),
    Param("wait_for_feedforward", True, "leader only: compute step k only once the feedforward stamped t_k "
          "arrived (lockstep); false uses the latest one (realtime)"),
    Param("answer_newest", False, "real time: answer only the newest of the measurements already queued, so "
          "that a late agent never answers a backlog (each is still validated)"),
    Param("state_file", "", "where this agent keeps its Algorithm 1 funnel, so that a restarted process "
          "continues with it (empty: nowhere)"),
    Param("measurement_timeout", 0.0, "real time: s (wall) without a valid measurement after which the agent "
          "commands zero (0: never)", min_value=0.0),
    Param("stale_zero_period", STALE_ZERO_PERIOD_S, "real time: s (wall) between the zero commands of a stale "
          "agent (the first is sent at once; never more often than every control period)", min_value=0.0),
    Param("cmd_subscribers", 1, "matched subscriptions (the world, a recorder) the command publisher must have "
          "before the first command", min_value=0),
    Param("edges_subscribers", 0, "matched subscriptions (a recorder) the edges publisher must have before the "
          "first command", min_value=0),
    Param("stamp_lead", 0.05, "s of sim time a measurement's stamp may be ahead of this node's clock (/clock "
          "is published at a finite rate)", min_value=0.0),
    Param("final_stamp_ns", 0, "the stamp of the run's last step: once it has answered it (and every reader "
          "acknowledged), the agent exits 0 (0: never)", min_value=0),
    Param("end_stamp_ns", 0, "sim time of the run's end: an agent whose clock reaches it exits 0 even if it "
          "missed the last step (0: never)", min_value=0),
    Param("realtime", False, "real time: a measurement stamped past the newest /clock (the world publishes one "
          "every step, before its measurements) is dropped, and a feedforward more than max(dt / 2, 2 ms) ahead "
          "of the run's schedule (nodes/run_clock.py); in lockstep, one more than a step past the newest"),
    Param("adapt_to_delay", False, "real time, law ppc: run the gain cap of this agent's own measured loop delay "
          "whenever it exceeds the declared bound (core/loop.py)"),
    Param("declared_delay_steps", 0, "the declared delay bound in periods that gain_cap_scale is for", min_value=0),
    Param("tolerated_delay_times", [0.0], "the times (s) from which tolerated_delay_steps hold"),
    Param("tolerated_delay_steps", [-1], "the largest loop delay in periods the law holds from each of "
          "tolerated_delay_times on (core/feasibility.tolerated_delay_profile), for the report of a larger "
          "measured one (< 0: unknown)"),
    Param("measurement_writers", ["/world", "/player"], "the nodes that may write our measurements (nodes/trust.py)"),
    Param("feedforward_writers", ["/leader"], "the nodes that may write our feedforward"),
)
ROBOT_PARAMETERS = (  # what turns the law's command into the robot's (core/robots.py; 0: no such limit)
    Param("robot_model", "single_integrator", f"one of {', '.join(rb.MODELS)}: a unicycle publishes linear.x = v, "
          "angular.z = omega, saturated"),
    Param("projection_distance", 0.0, "a unicycle's projection distance d, m", min_value=0.0),
    Param("wheel_radius", 0.0, "m", min_value=0.0),
    Param("axle_length", 0.0, "wheel separation, m", min_value=0.0),
    Param("max_wheel_speed", 0.0, "rad/s", min_value=0.0),
    Param("max_linear_speed", 0.0, "m/s", min_value=0.0),
    Param("max_angular_speed", 0.0, "rad/s", min_value=0.0),
)
#: a real sensor reads a neighbour up to this share past its sensing radius (range noise); a
#: measurement beyond it, or inside the collision radius by as much, is implausible
SENSING_SLACK = 0.05
MIN_AHEAD_S = 0.002  # real time: the least tolerance of a stamp ahead of the run's clock


class AgentNode(PPCNode):
    def __init__(self, **kwargs):
        super().__init__("agent", **kwargs)
        self.spec = self._spec_from_parameters()
        i = self.spec.agent
        self.frame = frames.agent_frame(i)
        self.controller = AgentController(self.spec)
        p = declare_table(self, PARAMETERS)
        self.leader, self.wait_ff, self.answer_newest = p.leader, p.wait_for_feedforward, p.answer_newest
        self.state_file, self.meas_timeout, self.zero_period = p.state_file, p.measurement_timeout, p.stale_zero_period
        self.need_cmd, self.need_edges = p.cmd_subscribers, p.edges_subscribers
        self.final_ns, self.end_ns = p.final_stamp_ns, p.end_stamp_ns
        lead = p.stamp_lead
        self.tolerated = DelayProfile(p.tolerated_delay_times, p.tolerated_delay_steps)
        self.robot = self._robot_from_parameters()
        reject_changes(self)
        self.lead_ns = convert.time_to_ns(lead)
        self.rate_hz = 1.0 / self.spec.dt if self.spec.dt > 0 else 0.0
        self.meas_codec = raw.NeighborsCodec(self.frame, self.spec.neighbors, self.spec.m)
        self.cmd_codec = raw.command_codec(self.frame, self.spec.m, self.robot.unicycle)
        self.saturated_steps = 0
        self.edges_codec = raw.CloudCodec(self.frame, convert.EDGE_FIELDS, len(self.spec.neighbors))
        self.ff_codec = raw.TwistCodec(self.frame, self.spec.m)
        self.cmd_pub = None  # created once our readers know their writers (_link_up)
        self._writer_matched = PublisherEventCallbacks(matched=self._on_writer_matched)  # edges and cmd_vel
        self.edges_pub = self.create_publisher(PointCloud2, topics.EDGES, qos.STATE,
                                               event_callbacks=self._writer_matched)
        self.meas_topic = self.resolve_topic_name(topics.NEIGHBORS)
        self.ff_topic = self.resolve_topic_name(topics.FEEDFORWARD)
        self.trust = [WriterTrust(self, self.meas_topic, p.measurement_writers, self._on_trust)]
        self.meas_sub = self.create_subscription(PointCloud2, topics.NEIGHBORS, self._on_neighbors, qos.CONTROL,
                                                 raw=True, event_callbacks=self._linked(self.trust[0]))
        self.trust[0].attach(self.meas_sub)
        self.ff_sub = None
        self._init_checks(p)
        self._pending_meas: dict[int, list] = {}
        self._pending_ff: dict[int, tuple] = {}
        self._latest_ff, self._latest_ff_ns = (0.0,) * self.spec.m, -1
        self._newest_meas = self._newest_ff = -1
        self._outside = (False,) * len(self.spec.neighbors)
        self._edges_listened = False  # whether /agent_<i>/edges has a reader (_watch_edges)
        self._cmd_matched = False
        self._held = None  # a measurement waiting for the command link (after a restart)
        self._held_since = None
        self._last_meas_wall = None
        self._stale = self._ff_stale = False
        self._ending = None  # (why, deadline) once the run's end was reached
        self.stale_periods = 0
        self.stale_zeros = 0
        self._last_zero = -math.inf  # time.monotonic() of the last stale zero sent
        self.skipped = 0  # answer_newest: steps between two answered measurements, never answered
        self._answered_ns = -1
        if self.leader:
            self.trust.append(WriterTrust(self, self.ff_topic, p.feedforward_writers, self._on_trust))
            self.ff_sub = self.create_subscription(TwistStamped, topics.FEEDFORWARD, self._on_feedforward, qos.CONTROL,
                                                   raw=True, event_callbacks=self._linked(self.trust[1]))
            self.trust[1].attach(self.ff_sub)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._link_timer = self.create_timer(LINK_POLL_S, self._link_up, clock=steady)
        self._release_timer = self.create_timer(LINK_POLL_S, self._release_held, clock=steady)
        if self.meas_timeout > 0 and self.spec.dt > 0:
            self.create_timer(self.spec.dt, self._check_stale, clock=steady)
        if self.end_ns > 0:
            self.create_timer(0.2, self._check_end, clock=steady)
        self.create_timer(EDGES_WATCH_S, self._watch_edges, clock=steady)
        resumed = self._load_funnel()
        self.get_logger().info(
            f"agent {i}: neighbours {list(self.spec.neighbors)}, law {self.spec.law}, "
            f"control period {self.spec.dt * 1e3:g} ms{', leader' if self.leader else ''}"
            f"{'; resumed its Algorithm 1 funnel of t = 0 from ' + self.state_file if resumed else ''}")

    def _linked(self, trust: WriterTrust) -> SubscriptionEventCallbacks:
        """A reader's matched events: our links come up (_link_up), and its writers are checked."""
        def matched(status):
            trust.check()
            self._link_up(status)
        return SubscriptionEventCallbacks(matched=matched)

    def _init_checks(self, p) -> None:
        """What makes an input believable: its stamp against the run's clock, its distances
        against each edge's radii, and its writers (docs/reliability.md)."""
        s = self.spec
        r_sij, r_cij = fn.combined_radii(s.r_s, np.asarray(s.neighbor_r_s), s.r_c, np.asarray(s.neighbor_r_c),
                                         s.performance.rc_rule)
        self._low_sq = ((np.asarray(r_sij) * (1.0 - SENSING_SLACK)) ** 2).tolist()
        self._high_sq = ((np.asarray(r_cij) * (1.0 + SENSING_SLACK)) ** 2).tolist()
        self.realtime = p.realtime
        self.run_clock = RunClock(self, p.measurement_writers)  # the agent's sim clock: no rclpy TimeSource
        self.ahead_ns = convert.time_to_ns(max(s.dt / 2.0, MIN_AHEAD_S))
        self.step_ns = convert.time_to_ns(s.dt)
        self.adaptation = (DelayAdaptation(self.rate_hz, p.declared_delay_steps, s.gain_cap_scale)
                           if p.adapt_to_delay and p.realtime and s.law == "ppc" else None)
        self._rx_wall = 0.0
        self.untrusted_steps = 0
        self.delay_steps_used = p.declared_delay_steps

    def _on_trust(self, state: str) -> None:
        """An input's trust changed: with a foreign writer every answer is zero; a measurement
        that came while a new writer was being resolved is answered once it is (trusted or not)."""
        # not once the run's end is reached: its writers leaving can look unresolved for a moment
        if state == FOREIGN and self.cmd_pub is not None and self._newest_meas >= 0 and self._ending is None:
            self.cmd_pub.publish(self.cmd_codec.encode(self._newest_meas, (0.0,) * self.spec.m))
        if state != PENDING and self._unresolved is not None and not any(t.state == PENDING for t in self.trust):
            held, self._unresolved = self._unresolved, None
            self._step(*held)

    @property
    def trusted(self) -> bool:
        return all([t.still_trusted() for t in self.trust])

    _unresolved = None  # (ns, rows, feedforward) held while a new writer is resolved

    # ------------------------------------------------------------------------------ parameters
    def _spec_from_parameters(self) -> AgentSpec:
        p = declare_table(self, SPEC_PARAMETERS)
        agent, m, neighbors, d, law, dt, rc_rule = p.agent_id, p.dimension, p.neighbors, p.distances, p.law, \
            p.control_period, p.rc_rule
        nrs, nrc, ndeg = p.neighbor_safety_radii, p.neighbor_sensing_radii, p.neighbor_degrees
        deg = len(neighbors)
        problems = []
        if law not in LAWS:
            problems.append(f"law: must be one of {list(LAWS)}, got {law!r}")
        if rc_rule not in fn.RC_RULES:
            problems.append(f"rc_rule: must be one of {list(fn.RC_RULES)}, got {rc_rule!r}")
        for name, vals in (("distances", d), ("neighbor_safety_radii", nrs), ("neighbor_sensing_radii", nrc),
                           ("neighbor_degrees", ndeg)):
            if len(vals) != deg:
                problems.append(f"{name}: needs one value per neighbour ({deg}), got {len(vals)}")
        if any(j < 1 or j == agent for j in neighbors) or len(set(neighbors)) != deg:
            problems.append(f"neighbors: must be distinct ids >= 1 other than {agent}, got {list(neighbors)}")
        if not all(np.isfinite(x) and x > 0 for x in d):
            problems.append("distances: must be finite and > 0")
        if law == "ppc" and dt <= 0:
            problems.append("control_period: the sampled-aware law 'ppc' needs a period > 0")
        if problems:
            raise NodeFailed("invalid parameters: " + "; ".join(problems), code=2)
        return AgentSpec(
            agent=agent, neighbors=tuple(neighbors), d=tuple(d), r_s=p.safety_radius, r_c=p.sensing_radius,
            neighbor_r_s=tuple(nrs), neighbor_r_c=tuple(nrc), degree=deg, neighbor_degrees=tuple(ndeg),
            performance=fn.PerformanceSpec(mu=p.mu, mu_upper=p.mu_upper, mu_lower=p.mu_lower, rho0=p.rho0,
                                           rho_inf=p.rho_inf, a=p.a, rc_rule=rc_rule),
            law=law, k=p.k, robust=RobustParams(k=p.k, epsilon=p.robust_epsilon, theta=p.robust_theta, w=p.robust_w),
            dt=dt, m=m, gain_cap_scale=p.gain_cap_scale)

    def _robot_from_parameters(self) -> rb.Robot:
        p = declare_table(self, ROBOT_PARAMETERS)
        if p.robot_model not in rb.MODELS:
            raise NodeFailed(f"robot_model: must be one of {list(rb.MODELS)}, got {p.robot_model!r}", code=2)
        limits = {name: getattr(p, name) or None for name in rb.LIMIT_FIELDS}  # 0: no such limit
        robot = rb.Robot(model=p.robot_model, projection_distance=p.projection_distance, **limits)
        problem = robot.problem(self.spec.m)
        if problem is not None:
            field, why = problem
            raise NodeFailed(f"{'robot_model' if field == 'model' else field}: {why}", code=2)
        return robot

    # -------------------------------------------------------------------------------- callbacks
    def _link_up(self, _status=None) -> None:
        """Our command publisher appears only once our readers know their writers (the world's
        measurements, the leader's feedforward). The world waits for it, so it never sends a
        step we could miss: a volatile reader that has not matched its writer yet loses what is
        sent meanwhile, although the writer already counts it (seen with a Discovery Server).
        Called on our readers' matched events, and by a slow poll (LINK_POLL_S)."""
        if self.cmd_pub is not None or self.meas_sub.get_publisher_count() < 1 or (
                self.ff_sub is not None and self.ff_sub.get_publisher_count() < 1):
            return
        self._link_timer.cancel()
        self.cmd_pub = self.create_publisher(TwistStamped, topics.CMD_VEL, qos.CONTROL,
                                             event_callbacks=self._writer_matched)

    def _on_neighbors(self, data: bytes) -> None:
        accepted = self._accept(data)
        if self.answer_newest:  # real time: what a late agent finds queued is validated, and only the newest answered
            for more in take_queued(self.meas_sub):
                accepted = self._accept(more) or accepted
            if accepted is None:
                return
            if self._answered_ns >= 0:
                self.skipped += round((accepted[0] - self._answered_ns) * self.rate_hz / 1e9) - 1
            self._answered_ns = accepted[0]
        if accepted is not None:
            self._answer(*accepted)

    def _accept(self, data: bytes):
        """(ns, rows) of a valid, plausible measurement newer than any accepted, else None
        (dropped, counted; a warm-up measurement is answered with zero). Nothing dropped moves
        the newest stamp accepted."""
        try:
            ns, rows = self.meas_codec.decode(data)
            if ns < 0:
                return self._warm_up(ns, rows)
            raw.check_plausible(rows, self._low_sq, self._high_sq)
            if self.rate_hz > 0:
                self._check_stamp(ns, self._newest_meas)
        except raw.Invalid as err:
            self.drop(self.meas_topic, err)
            return None
        self._newest_meas = ns
        self._last_meas_wall = time.monotonic()
        self._rx_wall = time.perf_counter()
        return ns, rows

    def _warm_up(self, ns: int, rows):
        """A warm-up measurement (nodes/warmup.py): answered at once with a zero command of its
        stamp, which the world never applies; the law does not see it. It is the measurement of
        q(0), so the first trusted one also runs Algorithm 1 (`_prepare_funnel`)."""
        raw.check_warmup_stamp(ns, self.rate_hz or 1.0)
        if self.cmd_pub is not None and self._newest_meas < 0:
            self.cmd_pub.publish(self.cmd_codec.encode(ns, (0.0,) * self.spec.m))
            if self.controller.funnel is None and self.trusted:
                self._prepare_funnel(rows)
        return None

    _warm_rows = None  # the warm-up measurement Algorithm 1 ran on (_prepare_funnel)

    def _prepare_funnel(self, rows) -> None:
        """Algorithm 1 on the warm-up's measurement of q(0), before the first step, so that step 0
        is answered as fast as any other (Algorithm 1 and the first law call cost a cold process
        up to 15 ms, more than a 100 Hz period). Step 0 checks that its measurement is this one
        (`_step`). An inadmissible q(0) is left for step 0 to report."""
        try:
            self.controller.ensure_funnel(rows)
        except fn.InadmissibleInitialState:
            return
        self._warm_rows = [list(r) for r in rows]
        if self.spec.law != "robust_conventional":  # its law has a state (d_hat); the others none
            self.controller.step(0.0, rows)  # the law's first call, with cold caches, off the clock
        self._log_funnel()
        self._save_funnel()

    def _answer(self, ns: int, rows) -> None:
        if not self._cmd_matched:  # at start and after a restart: not everyone may hear us yet
            self._cmd_matched = self._heard()
            if not self._cmd_matched:
                if self._held is None:
                    self._held_since = time.monotonic()
                    self.get_logger().info(f"holding the measurement of t = {ns / 1e9:g} s until our writers know "
                                           f"their readers: {self._reader_counts()}")
                self._held = (ns, rows)
                return
        self._measured(ns, rows)

    def _check_stamp(self, ns: int, newest_ns: int, measurement: bool = True) -> None:
        """raw.check_stamp against the run's clock. Real time: a measurement against the newest
        /clock (RunClock.latest_ns), a feedforward against the latest sim time the run can be at
        with a tolerance of max(dt / 2, MIN_AHEAD_S). Lockstep: the next genuine stamp is the
        newest accepted plus one step; a first one (at the start, after a restart) is checked
        against our sim clock with stamp_lead."""
        clock = self.run_clock
        if self.realtime and measurement and clock.latest_ns is not None:
            latest = clock.latest_ns if ns <= clock.latest_ns else clock.catch_up()
            raw.check_stamp(ns, self.rate_hz, newest_ns, latest, 0)
        elif self.realtime and (now := clock.now_ns()) is not None:
            raw.check_stamp(ns, self.rate_hz, newest_ns, now, self.ahead_ns)
        elif newest_ns >= 0:
            raw.check_stamp(ns, self.rate_hz, newest_ns, newest_ns, self.step_ns)
        else:
            raw.check_stamp(ns, self.rate_hz, newest_ns, self._now_ns(newest_ns), self.lead_ns)

    def _now_ns(self, newest_ns: int) -> int:
        """"Now" for the stamp check: our sim clock, or the newest stamp we accepted on that
        topic if the clock is behind it. Over a lossy link /clock lags (our /clock reader is
        best effort, as rclpy's is: a lost tick is never resent, and in lockstep the next one
        waits for our answer), so the next step's stamp must count from what we already heard;
        a stamp far ahead of both is still refused."""
        now = self.run_clock.latest_ns or 0
        return max(now, newest_ns) if now > 0 else now

    def _heard(self) -> bool:
        """Our writers know every reader they must (the world and a recorder: a writer sends
        nothing to a reader it has not matched yet, even when the reader has matched it)."""
        heard = (self.cmd_pub is not None and self.cmd_pub.get_subscription_count() >= self.need_cmd
                 and self.edges_pub.get_subscription_count() >= self.need_edges)
        if heard:
            self._watch_edges()
        return heard

    def _reader_counts(self) -> str:
        cmd = self.cmd_pub.get_subscription_count() if self.cmd_pub is not None else 0
        return (f"cmd_vel {cmd} of {self.need_cmd}, edges {self.edges_pub.get_subscription_count()} of "
                f"{self.need_edges}")

    def _watch_edges(self) -> None:
        """Asking for the reader count every period cost more than a law evaluation; a reader
        that comes later (a viewer) gets the edges within EDGES_WATCH_S. A recorder is counted
        before the first command (`_heard`), so a bag has every step's edges."""
        self._edges_listened = self.edges_pub.get_subscription_count() > 0

    def _on_writer_matched(self, _status=None) -> None:
        """A reader of our edges or commands came or went: a held command may go out, and at the
        end, the last reader's leaving is what the agent waits for (_end)."""
        self._release_held()
        if self._ending is not None:
            self._poll_acks()

    def _release_held(self, _status=None) -> None:
        """On our writers' matched events (and the slow poll, until the first command could go
        out; then it is not needed again: a restarted agent is a new process): send the command
        of a measurement held for want of readers."""
        if self._cmd_matched and self._held is None:
            self._release_timer.cancel()
        elif self._held is not None and self._heard():
            self._cmd_matched = True
            held, self._held = self._held, None
            self.get_logger().info(f"our writers know their readers after {time.monotonic() - self._held_since:.2f} s: "
                                   f"answering t = {held[0] / 1e9:g} s")
            self._rx_wall = 0.0  # its wait for the links is no loop delay (_measure_delay)
            self._measured(*held)

    def _measured(self, ns: int, rows) -> None:
        if self.leader and self.wait_ff:
            self._pending_meas[ns] = rows
            self._try_step(ns)
        else:
            self._step(ns, rows, self._feedforward_for(ns))

    def _feedforward_for(self, ns: int) -> tuple:
        """Real time: the latest feedforward while it is fresh (measurement_timeout), else zero."""
        if not self.leader:
            return self._latest_ff
        fresh = self._latest_ff_ns >= 0 and (self.meas_timeout <= 0 or ns - self._latest_ff_ns
                                             <= convert.time_to_ns(self.meas_timeout))
        if fresh == self._ff_stale:  # a transition
            self._ff_stale = not fresh
            self.publish_status(DiagnosticStatus.WARN if not fresh else DiagnosticStatus.OK,
                                f"agent_{self.spec.agent}/feedforward",
                                "stale feedforward: using zero" if not fresh else "feedforward fresh again")
        return self._latest_ff if fresh else (0.0,) * self.spec.m

    def _on_feedforward(self, data: bytes) -> None:
        try:
            ns, ff = self.ff_codec.decode(data)
            if self.rate_hz > 0:
                self._check_stamp(ns, self._newest_ff, measurement=False)
        except raw.Invalid as err:
            return self.drop(self.ff_topic, err)
        self._newest_ff = ns
        self._latest_ff, self._latest_ff_ns = ff, ns
        if self.wait_ff:
            self._pending_ff[ns] = ff
            self._try_step(ns)

    def _try_step(self, ns: int) -> None:
        if ns in self._pending_meas and ns in self._pending_ff:
            self._step(ns, self._pending_meas.pop(ns), self._pending_ff.pop(ns))
            # anything older can never be completed: drop it
            for pending in (self._pending_meas, self._pending_ff):
                for old in [s for s in pending if s < ns]:
                    del pending[old]

    def _check_stale(self) -> None:
        """Real time, every period: no valid measurement for measurement_timeout -> command zero
        at once, then every stale_zero_period while stale (STALE_ZERO_PERIOD_S). Not after the
        last step: no measurement is due then, and the zeros would keep a recorder (which stops
        once its topics are quiet) from ever leaving."""
        if self._last_meas_wall is None or self._ending is not None:
            return
        now = time.monotonic()
        stale = now - self._last_meas_wall > self.meas_timeout
        if stale != self._stale:
            self._stale = stale
            self.publish_status(DiagnosticStatus.WARN if stale else DiagnosticStatus.OK,
                                f"agent_{self.spec.agent}/measurements",
                                "stale measurements: commanding zero" if stale else "measurements fresh again")
            if stale:  # one call site per severity: rclpy refuses a site whose severity changes
                self.get_logger().warning(f"no valid measurement for {self.meas_timeout:g} s: commanding zero")
            else:
                self.get_logger().info("measurements fresh again")
            self._last_zero = -math.inf  # the first zero of a stale spell goes at once
        if not stale or self.cmd_pub is None:
            return
        self.stale_periods += 1
        if now - self._last_zero >= self.zero_period:
            self._last_zero = now
            self.stale_zeros += 1
            self.cmd_pub.publish(self.cmd_codec.encode(self._newest_meas, (0.0,) * self.spec.m))

    def _step(self, ns: int, rows, feedforward) -> None:
        """One period, on Python floats (core AgentController.step): numpy's per-call cost,
        paid with cold caches after every wake-up, was most of a step (docs/performance.md)."""
        t = ns / 1e9
        trusted = self.trusted
        if not trusted and any(tr.state == PENDING for tr in self.trust):
            self._unresolved = (ns, rows, feedforward)  # answered once the new writer is resolved
            return
        if self._warm_rows is not None:  # Algorithm 1 ran on the warm-up's q(0): is it step 0's?
            warm, self._warm_rows = self._warm_rows, None
            if [list(r) for r in rows] != warm:
                self.controller.funnel = None  # not the same q(0): Algorithm 1 on this one
        first = self.controller.funnel is None
        try:
            if not trusted:  # an input has a foreign writer: no law, a zero command
                self.controller.ensure_funnel(rows)  # Algorithm 1 is of t = 0, whatever follows
            else:
                view = self.controller.step(t, rows)
        except fn.InadmissibleInitialState as err:
            return self._fail(f"Algorithm 1 at t = {t:g} s: {err}", code=3)
        if first:
            self._log_funnel()
            self._save_funnel()
        if not trusted:
            self.untrusted_steps += 1
            self.cmd_pub.publish(self.cmd_codec.encode(ns, (0.0,) * self.spec.m))
            return
        u = [x + f for x, f in zip(view.u, feedforward)] if self.leader else view.u
        if not all(map(math.isfinite, u)):
            self._report(convert.ns_to_stamp(ns), t, view, diverged=True)
            u = [0.0] * self.spec.m
        self.cmd_pub.publish(self._command(ns, u))
        if self.adaptation is not None and not first:  # Algorithm 1's first step is no loop delay
            self._measure_delay(ns)
        if self._edges_listened:  # monitoring: only built when someone listens
            if all(map(math.isfinite, view.margin)):  # nothing non-finite is published
                rec = self.edges_codec.records
                rec["id"], rec["e"], rec["e_lower"], rec["e_upper"], rec["margin"] = (
                    self.spec.neighbors, view.e, view.e_lower, view.e_upper, view.margin)
                self.edges_pub.publish(self.edges_codec.encode(ns, rec))
        outside = view.outside
        if outside != self._outside:
            self._report(convert.ns_to_stamp(ns), t, view)
            self._outside = outside
        if ns == self.final_ns:
            self._answered_last_step(t)

    def _command(self, ns: int, u) -> bytes:
        """The command's bytes: u itself, or a unicycle's twist saturated as its wheels allow."""
        if not self.robot.unicycle:
            return self.cmd_codec.encode(ns, u)
        v, omega, saturated = rb.twist(self.robot, u)
        self.saturated_steps += saturated
        return self.cmd_codec.encode(ns, (v, omega))

    def _measure_delay(self, ns: int) -> None:
        """Real time: this answer's measured loop delay (core/loop.py); a larger one than the gain
        cap assumes changes the cap, reported, and so is a delay the funnel cannot hold."""
        clock = self.run_clock
        rx, now = clock.now_ns(self._rx_wall), clock.now_ns()
        if rx is None or self._rx_wall == 0.0:
            return
        change = self.adaptation.add((rx - ns) / 1e9, (now - ns) / 1e9)
        if change is None:
            return
        d, c = change
        self.controller.set_gain_cap_scale(c)
        self.delay_steps_used = max(self.delay_steps_used, d)
        lat = self.adaptation.estimator.latency_s() * 1e3
        line = (f"measured loop delay {lat:.3g} ms (p90): the gain cap now assumes {d} period(s) of delay "
                f"(cap scale {c:.4g})")
        tolerated = self.tolerated.at(ns / 1e9)
        if 0 <= tolerated < d:
            line += f"; INFEASIBLE: the funnels hold at most {tolerated} period(s) of delay now at this rate"
            self.get_logger().error(line)
        else:
            self.get_logger().info(line)
        level = DiagnosticStatus.ERROR if 0 <= tolerated < d else DiagnosticStatus.WARN
        self.publish_status(level, f"agent_{self.spec.agent}/loop_delay", line, delay_steps=d, latency_ms=lat)

    def _answered_last_step(self, t: float) -> None:
        """A delayed last measurement may come after the clock's end (_check_end): the agent is
        then already waiting for its readers, and its log says what happened."""
        why = f"answered the last step (t = {t:g} s)"
        if self._ending is None:
            self._end(why)
        elif not self.done.done():
            self._ending = (f"{why}, after its clock had reached the run's end", self._ending[1])

    # ---------------------------------------------------------------------- the run's end
    def _check_end(self) -> None:
        if (self.run_clock.latest_ns or 0) >= self.end_ns:
            self._end("the run's clock reached its end")

    def _end(self, why: str) -> None:
        """Exit 0 once every reader has what we published: on a machine of its own an agent
        has no launcher-side world to wait for (docs/multi_host.md). The acknowledgements are
        polled, never waited for in a callback: grouped agents share one executor, and a
        reliable writer may learn of an ack only at its next heartbeat. The readers' leaving
        comes as our writers' matched events (_on_writer_matched); END_POLL_S is the safety net."""
        if self.done.done() or self._ending is not None:
            return
        self._ending = (why, time.monotonic() + END_ACK_TIMEOUT_S)
        self._poll_acks()
        if not self.done.done():
            self.create_timer(END_POLL_S, self._poll_acks, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _poll_acks(self) -> None:
        if self.done.done():
            return
        why, deadline = self._ending
        # until every reader has left (the world and a recorder leave once they hold everything:
        # a reader may drop the unread samples of a writer that goes away), and has acked
        pending = [p for p in (self.cmd_pub, self.edges_pub)
                   if p is not None and (p.get_subscription_count() > 0
                                         or not p.wait_for_all_acked(Duration(nanoseconds=0)))]
        if pending and time.monotonic() < deadline:
            return
        for pub in pending:
            self.get_logger().warning(f"{pub.topic_name}: a reader was still there {END_ACK_TIMEOUT_S:g} s after "
                                      f"the last step")
        self.get_logger().info(f"done: {why}")
        self._finish(0)

    # ---------------------------------------------------------------------- funnel state
    def _save_funnel(self) -> None:
        """Keep Algorithm 1's result where a restarted process of this agent finds it."""
        if not self.state_file:
            return
        f = self.controller.funnel
        state = {"agent": self.spec.agent, "neighbors": list(self.spec.neighbors),
                 "funnel": f.to_plain()}
        path = Path(self.state_file)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state))  # floats round-trip exactly (repr)
        tmp.replace(path)

    def _load_funnel(self) -> bool:
        path = Path(self.state_file) if self.state_file else None
        if path is None or not path.exists():
            return False
        try:
            state = json.loads(path.read_text())
            if state["agent"] != self.spec.agent or state["neighbors"] != list(self.spec.neighbors):
                raise ValueError("it belongs to another agent or graph")
            f = fn.Funnel.from_plain(state["funnel"])
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise NodeFailed(f"state_file {path}: unreadable funnel state ({err})", code=2) from None
        self.controller.funnel = f
        return True

    _unresolved = None  # lockstep: a step held while a writer of its inputs is not resolved

    def stats(self) -> dict:
        return {**super().stats(), "stale_measurement_periods": self.stale_periods,
                "stale_zero_commands": self.stale_zeros, "skipped_measurements": self.skipped,
                "untrusted_steps": self.untrusted_steps, "delay_bound_steps_used": self.delay_steps_used,
                "saturated_steps": self.saturated_steps,
                "foreign_writers": {t.topic: t.most_foreign for t in self.trust if t.most_foreign}}

    def _log_funnel(self) -> None:
        """At start-up (after Algorithm 1): each edge's bounds and, for the PPC laws, from when
        the exact law's gain exceeds what is stable at this control period."""
        f, s = self.controller.funnel, self.spec
        binds = None
        if s.law in ("ppc", "ppc_exact") and s.dt > 0:
            binds = cap_binds_from(f, f.d ** 2, s.k, s.dt, self.controller.cap_weight)
        for k, j in enumerate(s.neighbors):
            line = (f"edge ({s.agent},{j}): Algorithm 1 bounds -{f.e_lo0[k]:.4g} < e < {f.e_up0[k]:.4g} at t = 0, "
                    f"-{f.e_lower(np.inf)[k]:.4g} < e < {f.e_upper(np.inf)[k]:.4g} in steady state")
            if binds is not None:
                when = "never" if not np.isfinite(binds[k]) else f"from t = {binds[k]:.3g} s"
                line += (f"; at dt = {s.dt * 1e3:g} ms the exact law's gain exceeds the stable cap {when}"
                         + (" (the aware law caps it there)" if s.law == "ppc" else " (ppc_exact: expect oscillation)"))
            self.get_logger().info(line)

    def _report(self, stamp, t, view, diverged=False) -> None:
        """A DiagnosticStatus per edge whose inside/outside state changed (or all, if diverged)."""
        arr = DiagnosticArray()
        arr.header.stamp = stamp
        i = self.spec.agent
        for k, j in enumerate(self.spec.neighbors):
            out = bool(view.outside[k])
            if not diverged and out == bool(self._outside[k]):
                continue
            excess = max(view.e_lower[k] - view.e[k], view.e[k] - view.e_upper[k], 0.0)
            st = DiagnosticStatus(
                level=DiagnosticStatus.ERROR if diverged else (DiagnosticStatus.WARN if out else DiagnosticStatus.OK),
                name=f"agent_{i}/funnel/{min(i, j)}-{max(i, j)}", hardware_id=self.frame,
                message=("non-finite command: published zero" if diverged else
                         ("edge left its funnel" if out else "edge back inside its funnel")))
            st.values = [KeyValue(key=key, value=f"{val:.9g}") for key, val in (
                ("t", t), ("e", view.e[k]), ("e_lower", view.e_lower[k]), ("e_upper", view.e_upper[k]),
                ("margin", view.margin[k]), ("excess", excess))]
            arr.status.append(st)
            if out and not diverged:
                self.get_logger().warning(f"t = {t:.4f} s: edge ({i},{j}) left its funnel by {excess:.3g} m "
                                          f"(e = {view.e[k]:.4g}, bounds [{view.e_lower[k]:.4g}, {view.e_upper[k]:.4g}])")
        if arr.status:
            self.diag_pub.publish(arr)


def parse_agent_ids(text: str) -> list[int]:
    """The value of `--agents` (here and in nodes/container.py): ValueError unless it is a
    comma-separated list of agent ids."""
    try:
        return [int(x) for x in text.split(",")]
    except ValueError:
        raise ValueError(f"--agents needs a comma-separated list of agent ids, e.g. --agents 1,2,3; "
                         f"got {text!r}") from None


def agent_factories(ids) -> list:
    """One AgentNode factory per agent id, each node in its own namespace /agent_<i>."""
    return [lambda i=i: AgentNode(namespace=topics.agent_namespace(i)) for i in ids]


def bridge_factories(ids) -> list:
    """One pose bridge factory per agent id (the lab interface), in the agent's namespace; no ids:
    one in the process's own namespace."""
    from .pose_bridge import PoseBridgeNode

    if not ids:
        return [PoseBridgeNode]
    return [lambda i=i: PoseBridgeNode(namespace=topics.agent_namespace(i)) for i in ids]


def main(args=None):
    """One agent (namespace given by `-r __ns:=/agent_<i>`), or, with `--agents 1,2,3`, several
    agent nodes in this one process and executor, each in its own namespace /agent_<i> with
    its own parameters (agents grouped per process, for machines with fewer cores than robots).
    `--bridge`: each agent's pose bridge too, in its process (the lab interface)."""
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if args is None else args
    plain = remove_ros_args(argv)
    ids = []
    if "--agents" in plain:
        at = plain.index("--agents") + 1
        try:
            ids = parse_agent_ids(plain[at] if at < len(plain) else "")
        except ValueError as err:
            print(f"error: {err}", file=sys.stderr)
            sys.exit(2)
    bridges = bridge_factories(ids) if "--bridge" in plain else []
    exit_process(run_nodes(agent_factories(ids) if ids else [AgentNode], argv, companions=bridges))


if __name__ == "__main__":
    main()
