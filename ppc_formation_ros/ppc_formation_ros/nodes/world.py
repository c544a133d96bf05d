"""The world-simulator node: it owns the truth (positions, frame rotations, disturbances, clock).

Each control step k it publishes /world/poses (positions and frame rotations) and every agent's
measurement R_i^T (q_j - q_i) on /agent_<i>/neighbors, stamped t_k, and /clock = t_k at
clock_rate_hz of sim time (every step if 0), as `ros2 bag play --clock` does. It turns
each local command back into world motion with the offline `sampled` method's own step
function, `plant_step` (docs/conventions.md "Step semantics").

Modes:
- lockstep: step k+1 starts only once every agent's command stamped t_k has arrived, so the
  run is deterministic whatever the load, and runs as fast as the machine allows;
- realtime: a wall-clock timer at rate_hz; each step holds the latest command of each agent
  (zero-order hold) and the node measures each measurement -> command latency.

At the end it writes `output` (npz: t, q, rotations, wall time, latencies) and exits 0.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from geometry_msgs.msg import PoseArray, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2

from ppc_formation_msgs_py import convert, frames, qos, topics

from ..core.errors import ScenarioError
from ..core.feasibility import analyze
from ..core.rotations import draw_rotations, local_measurements
from ..core.scenario import load_scenario
from ..core.simulate import plant_step, sample_time
from .params import declare, reject_changes
from .spin import NodeFailed, run_node

MODES = ("lockstep", "realtime")


class WorldNode(Node):
    def __init__(self, **kwargs):
        super().__init__("world", **kwargs)
        self.done = Future()
        self.failure = None
        path = declare(self, "scenario", "", "scenario YAML file (config/README.md)")
        self.mode = declare(self, "mode", "lockstep", f"one of {', '.join(MODES)}")
        rate = declare(self, "rate_hz", 0.0, "control rate in Hz (0: the scenario's)", min_value=0.0)
        duration = declare(self, "duration", 0.0, "simulated seconds (0: the scenario's)", min_value=0.0)
        scale = declare(self, "disturbance_scale", -1.0, "disturbance scale (< 0: the scenario's)")
        seed = declare(self, "frame_seed", -1, "frame rotations: -1 identity, else the seed of uniform rotations")
        self.output = declare(self, "output", "", "npz file written at the end (empty: none)")
        self.start_timeout = declare(self, "start_timeout", 60.0, "s to wait for every endpoint to match")
        self.step_timeout = declare(self, "step_timeout", 20.0, "lockstep: s without progress before failing")
        clock_rate = declare(self, "clock_rate_hz", 100.0, "sim-time rate of /clock (0: every step); like "
                             "`ros2 bag play --clock HZ`, since nodes only need it for their ROS time", min_value=0.0)
        self.progress_period = declare(self, "progress_period", 2.0, "s between progress lines (0: none)")
        self.extra_subs = declare(self, "extra_subscribers", 0, "nodes besides the agents and the leader (a recorder) "
                                  "that subscribe to every world topic; the first step waits for them", min_value=0)
        self.pose_subs = declare(self, "pose_subscribers", 0, "tools that subscribe to /world/poses only (the "
                                 "markers node); the first step waits for them too", min_value=0)
        law = declare(self, "law", "", "the agents' law, for the feasibility report (empty: the scenario's)")
        reject_changes(self)
        if self.mode not in MODES:
            raise NodeFailed(f"mode: must be one of {list(MODES)}, got {self.mode!r}", code=2)
        try:
            sc = load_scenario(path)
            sc = sc.with_overrides(method="sampled", rate_hz=rate or None, duration=duration or None,
                                   disturbance_scale=scale if scale >= 0 else None,
                                   frame_seed=seed if seed >= 0 else None)
        except ScenarioError as err:
            raise NodeFailed(str(err), code=2) from None
        self.sc = sc
        n, m = sc.n, sc.m
        self.rotations = draw_rotations(n, m, sc.frame_seed)
        self.quaternions = [convert.rotation_to_quaternion(r) for r in self.rotations]
        self.disturbance = sc.scaled_disturbance()
        self.neighbors = [sc.formation.neighbors(i) for i in range(1, n + 1)]
        self.n_steps = sc.steps
        self.q = np.empty((self.n_steps + 1, n, m))
        self.q[0] = sc.q0
        self.t = np.array([sample_time(k, sc.rate_hz) for k in range(self.n_steps + 1)])
        self.ns = [convert.time_to_ns(tk) for tk in self.t]
        self.clock_every = max(1, int(np.ceil(sc.rate_hz / clock_rate))) if clock_rate > 0 else 1
        self.k = 0
        self.u = np.zeros((n, m))  # latest world-frame command of each agent
        self.received = np.zeros(n, dtype=bool)
        self.sent_wall = np.full(self.n_steps + 1, np.nan)
        self.latency = np.full((self.n_steps + 1, n), np.nan)
        self.started = False
        self.wall_start = self.wall_end = None

        self.clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, qos.CLOCK)
        self.poses_pub = self.create_publisher(PoseArray, topics.WORLD_POSES, qos.STATE)
        self.meas_pubs = [self.create_publisher(PointCloud2, topics.neighbors(i), qos.CONTROL)
                          for i in range(1, n + 1)]
        self.cmd_subs = [self.create_subscription(TwistStamped, topics.cmd_vel(i),
                                                  lambda msg, a=i: self._on_cmd(a, msg), qos.CONTROL)
                         for i in range(1, n + 1)]
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)  # the world is the clock: its timers are wall time
        self._t_created = time.monotonic()
        self._last_progress_wall = None
        self._last_step_change = time.monotonic()
        self._start_timer = self.create_timer(0.02, self._check_matched, clock=self._steady)
        self._watch = self.create_timer(0.5, self._watchdog, clock=self._steady)
        for line in analyze(sc, sc.rate_hz, law or None).lines():
            self.get_logger().info(line)
        self.get_logger().info(
            f"{sc.name}: n = {n}, {m}D, {self.mode} at {sc.rate_hz:g} Hz for {sc.duration:g} s "
            f"({self.n_steps} steps), frames {'identity' if sc.frame_seed is None else f'seed {sc.frame_seed}'}, "
            f"disturbance x{sc.disturbance_scale:g}")

    # ------------------------------------------------------------------------------ start-up
    def _unmatched(self) -> list[str]:
        """Endpoints not matched yet. Each of our publishers must have its matched subscriptions:
        the agent (neighbours), the leader (poses), every sim-time node (clock), plus extras."""
        extra, leader = self.extra_subs, int(self.sc.leader is not None)
        out = [topics.neighbors(i + 1) for i, p in enumerate(self.meas_pubs) if p.get_subscription_count() < 1 + extra]
        out += [topics.cmd_vel(i + 1) for i, s in enumerate(self.cmd_subs) if s.get_publisher_count() < 1]
        if self.poses_pub.get_subscription_count() < leader + extra + self.pose_subs:
            out.append(topics.WORLD_POSES)
        if self.clock_pub.get_subscription_count() < self.sc.n + leader + extra:
            out.append(topics.CLOCK)
        if self.sc.leader is not None:
            ff = topics.feedforward(self.sc.leader)
            if self.count_publishers(ff) < 1 or self.count_subscribers(ff) < 1:
                out.append(ff)
        return out

    def _check_matched(self) -> None:
        missing = self._unmatched()
        if not missing:
            self._start_timer.cancel()
            self.get_logger().info(f"all endpoints matched after {time.monotonic() - self._t_created:.2f} s; starting")
            self.started = True
            self.wall_start = time.perf_counter()
            self._last_progress_wall = self.wall_start
            self._publish_step(0)
            if self.mode == "realtime":
                self._tick_timer = self.create_timer(self.sc.dt, self._tick, clock=self._steady)
        elif time.monotonic() - self._t_created > self.start_timeout:
            self._fail(f"timed out after {self.start_timeout:g} s waiting for endpoints to match: "
                       f"{', '.join(missing)}")

    # ---------------------------------------------------------------------------- stepping
    def _publish_step(self, k: int) -> None:
        stamp = convert.ns_to_stamp(self.ns[k])
        q = self.q[k]
        if k % self.clock_every == 0 or k == self.n_steps:
            self.clock_pub.publish(ClockMsg(clock=stamp))
        self.poses_pub.publish(convert.poses_to_msg(stamp, frames.WORLD, q, None, self.quaternions))
        self.sent_wall[k] = time.perf_counter()
        if k == self.n_steps:
            return
        for i in range(1, self.sc.n + 1):
            rel = local_measurements(q, self.rotations, i, self.neighbors[i - 1])
            self.meas_pubs[i - 1].publish(convert.neighbors_to_msg(stamp, frames.agent_frame(i),
                                                                   self.neighbors[i - 1], rel))

    def _advance(self) -> None:
        """q_{k+1} from q_k and the held commands; then publish step k+1 (or finish)."""
        k = self.k
        self.q[k + 1] = plant_step(self.q[k], self.t[k], self.t[k + 1], self.u, self.disturbance)
        if not np.all(np.isfinite(self.q[k + 1])):
            return self._fail(f"non-finite state at t = {self.t[k + 1]:g} s")
        self.k = k + 1
        self.received[:] = False
        self._last_step_change = time.monotonic()
        self._publish_step(self.k)
        self._progress()
        if self.k == self.n_steps:
            self._finish()

    def _on_cmd(self, agent: int, msg: TwistStamped) -> None:
        if not self.started or self.k >= self.n_steps:
            return
        ns = convert.stamp_to_ns(msg.header.stamp)
        a = agent - 1
        u_local = convert.twist_to_vector(msg, self.sc.m)
        if self.mode == "realtime":
            k = self._step_of(ns)
            if k is not None and np.isnan(self.latency[k, a]):
                self.latency[k, a] = time.perf_counter() - self.sent_wall[k]
            self.u[a] = self.rotations[a] @ u_local
            return
        if ns != self.ns[self.k]:
            self.get_logger().warning(f"agent {agent}: command stamped {ns} ns ignored (step {self.k} is "
                                      f"{self.ns[self.k]} ns)")
            return
        self.u[a] = self.rotations[a] @ u_local
        self.received[a] = True
        if self.received.all():
            self._advance()

    def _step_of(self, ns: int):
        k = int(round(ns / 1e9 * self.sc.rate_hz))
        return k if 0 <= k <= self.n_steps and self.ns[k] == ns else None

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

    def _watchdog(self) -> None:
        if (self.started and self.mode == "lockstep" and self.k < self.n_steps
                and time.monotonic() - self._last_step_change > self.step_timeout):
            missing = [i + 1 for i in range(self.sc.n) if not self.received[i]]
            self._fail(f"no progress for {self.step_timeout:g} s at step {self.k}: no command yet from agents {missing}")

    def _finish(self) -> None:
        self.wall_end = time.perf_counter()
        if self.output:
            np.savez(self.output, t=self.t, q=self.q, rotations=self.rotations,
                     wall_time_s=self.wall_end - self.wall_start, steps=self.n_steps,
                     latency_s=self.latency if self.mode == "realtime" else np.zeros((0, self.sc.n)),
                     mode=self.mode, frame_seed=-1 if self.sc.frame_seed is None else self.sc.frame_seed)
        self.get_logger().info(f"done: {self.n_steps} steps in {self.wall_end - self.wall_start:.3f} s")
        for pub in (self.poses_pub, self.clock_pub):  # the last step must reach the recorder before we exit
            pub.wait_for_all_acked(Duration(seconds=2.0))
        self.done.set_result(0)

    def _fail(self, message: str, code: int = 1) -> None:
        if self.failure is None:
            self.failure = NodeFailed(message, code)
            if not self.done.done():
                self.done.set_result(code)


def main(args=None):
    sys.exit(run_node(WorldNode, args))


if __name__ == "__main__":
    main()
