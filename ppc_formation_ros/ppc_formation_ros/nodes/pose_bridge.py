"""The pose bridge of the lab interface (docs/robots.md "The lab's interface"): one robot's agent on
the topics a lab has, a pose per robot (motion capture or odometry) and a cmd_vel per robot.

It reads `/<robot>/pose` (PoseStamped, frame `world`) of its robot and of each neighbour's, and
gives its agent the measurement the world would, z_ij = R_i^T (xi_j - xi_i) in the agent's own
frame (core/robots.measurement_from_poses: a unicycle's frame is R(theta_i), its point
xi = p + d (cos, sin); a point's frame is its pose's orientation), stamped with the poses' stamp.
It forwards the agent's command to `/<robot>/cmd_vel` in the body frame: TwistStamped in
`base_link`, or Twist (`stamped_cmd_vel`, as Nav2's enable_stamped_cmd_vel). The agent node is
unchanged: the bridge writes its measurements and reads its commands.

- A measurement goes out once its robot's pose and each neighbour's of the same stamp are in. A
  robot's poses have stopped when they lag the newest step's for `pose_timeout` (a world that
  pauses delays every pose alike), or, in real time, when none came for that long. A neighbour
  whose poses stopped (its own bridge stopped it) is measured at its last pose, and the steps so
  measured are counted.
- A robot whose own poses stop is stopped: a zero command at once (stamped with
  the newest step any pose named), then for each newer step in lockstep or every
  `stale_zero_period` in real time, and a /diagnostics WARN; the agent's commands are not
  forwarded until its pose comes back.
- A pose that is malformed, non-finite, off the run's grid or not newer than its robot's newest
  (`stale`) is dropped and counted; the newest one again, as the world resends a step to a
  restarted agent, is nothing new. Inputs from an unexpected writer are dropped, and held while
  the writer is not resolved yet (nodes/trust.py).

The end: once it has forwarded its agent's command of the run's last step (`last_stamp_ns`), or a
pose past that step came while its robot was stopped, the bridge leaves its agent's command
topic: the agent ends only once the readers of its commands have left (nodes/agent.py).

Start-up: the cmd_vel publisher, which the world waits for, is created only once the pose readers
know the world's writer, the measurement writer knows its readers (the agent, a recorder) and the
command reader the agent's writer; a command that comes before its writer knows its readers (the
world, a recorder) is held, the newest only, and sent once they are matched.
"""
from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from sensor_msgs.msg import PointCloud2

from ppc_formation_msgs_py import convert, frames, qos, raw, topics

from ..core import robots as rb
from .base import LINK_POLL_S, PPCNode
from .params import Param, declare_table, reject_changes
from .spin import NodeFailed, exit_process, run_node
from .trust import PENDING, TRUSTED, WriterTrust

PARAMETERS = (
    Param("agent_id", 1, "the agent i this bridge serves", min_value=1),
    Param("robot", "robot_1", "its robot's name: it reads /<robot>/pose and writes /<robot>/cmd_vel"),
    Param("neighbors", [0], "the neighbours' agent ids j, in the agent's edge order"),
    Param("neighbor_robots", [""], "the neighbours' robot names, in the same order"),
    Param("dimension", 2, "space dimension m", min_value=2, max_value=3),
    Param("robot_model", "single_integrator", f"one of {', '.join(rb.MODELS)}"),
    Param("projection_distance", 0.0, "a unicycle's projection distance d, m", min_value=0.0),
    Param("rate_hz", 1000.0, "the run's control rate: the grid of the stamps", min_value=0.0),
    Param("stamped_cmd_vel", True, "/<robot>/cmd_vel is TwistStamped (else Twist)"),
    Param("lockstep", True, "a stopped robot answers every step with a zero (else every stale_zero_period)"),
    Param("pose_timeout", 0.5, "s (wall) a robot's poses may lag the newest step's (in real time, or stop) before "
          "it counts as lost (0: never)", min_value=0.0),
    Param("stale_zero_period", 0.1, "real time: s (wall) between a stopped robot's zero commands", min_value=0.0),
    Param("measurement_subscribers", 1, "readers (the agent, a recorder) of the measurements before the bridge "
          "goes up", min_value=1),
    Param("cmd_subscribers", 1, "readers (the world, a recorder) of /<robot>/cmd_vel before a command goes out",
          min_value=1),
    Param("last_stamp_ns", 0, "the stamp of the run's last step: a pose past it (the run's end) is not measured "
          "(0: no end)", min_value=0),
    Param("pose_writers", ["/world"], "the nodes that may write the poses"),
    Param("command_writers", [""], "the node that may write the agent's commands (empty: /agent_<i>/agent)"),
)
WATCH_S = 0.01  # how often the bridge looks for poses that stopped (wall s)
NEWEST_NONE = -(2 ** 63)  # no pose yet (warm-up stamps are negative)


class PoseBridgeNode(PPCNode):
    def __init__(self, **kwargs):
        super().__init__(topics.POSE_BRIDGE, **kwargs)
        p = declare_table(self, PARAMETERS)
        reject_changes(self)
        self._check(p)
        self.agent, self.m, self.rate_hz, self.lockstep = p.agent_id, p.dimension, p.rate_hz, p.lockstep
        self.robot = rb.Robot(model=p.robot_model, projection_distance=p.projection_distance)
        self.names = [p.robot, *p.neighbor_robots]  # row 0: this bridge's robot
        self.pose_timeout, self.zero_period = p.pose_timeout, p.stale_zero_period
        self.need_meas, self.need_cmd = p.measurement_subscribers, p.cmd_subscribers
        self.last_ns = p.last_stamp_ns or math.inf
        n = len(self.names)
        self.newest = [NEWEST_NONE] * n
        self.pose = np.zeros((n, self.m))
        self.heading = np.zeros(n) if self.robot.unicycle else None
        self.own_frame = np.eye(self.m)
        self.arrived = [math.inf] * n  # time.monotonic() of each robot's newest pose
        self.measured = NEWEST_NONE
        self.newest_step = NEWEST_NONE  # the newest stamp of any pose, up to the run's last step
        self.newest_any, self.newest_at = NEWEST_NONE, math.inf  # ... past it too, and when it came
        self.lost, self.stopped_at = [False] * n, -math.inf
        self.held_steps = self.zero_commands = 0
        self._init_endpoints(p)
        self.get_logger().info(f"pose bridge: agent {self.agent} on /{p.robot}, neighbours {list(p.neighbor_robots)}")

    def _check(self, p) -> None:
        problems = []
        if p.robot_model not in rb.MODELS:
            problems.append(f"robot_model: must be one of {list(rb.MODELS)}, got {p.robot_model!r}")
        if p.robot_model == "unicycle" and (p.projection_distance <= 0 or p.dimension != 2):
            problems.append("robot_model unicycle: needs dimension 2 and projection_distance > 0")
        if len(p.neighbors) != len(p.neighbor_robots) or not all(p.neighbor_robots):
            problems.append("neighbor_robots: one name per neighbour")
        if problems:
            raise NodeFailed("invalid parameters: " + "; ".join(problems), code=2)

    def _init_endpoints(self, p) -> None:
        self.pose_codec = raw.PoseStampedCodec(frames.WORLD)
        self.meas_codec = raw.NeighborsCodec(frames.agent_frame(self.agent), p.neighbors, self.m)
        self.agent_codec = raw.command_codec(frames.agent_frame(self.agent), self.m, self.robot.unicycle)
        self.out_codec = raw.TwistValuesCodec(frames.BASE_LINK, p.stamped_cmd_vel)
        self.out_type = TwistStamped if p.stamped_cmd_vel else Twist
        self.cmd_topic = topics.robot_cmd_vel(p.robot)
        self.agent_cmd_topic = topics.cmd_vel(self.agent)
        self.meas_pub = self.create_publisher(PointCloud2, topics.neighbors(self.agent), qos.CONTROL)
        self.trust = [WriterTrust(self, topics.robot_pose(name), p.pose_writers,
                                  on_change=lambda state, r=r: self._on_trust(r, state))
                      for r, name in enumerate(self.names)]
        writer = p.command_writers[0] or topics.node_of_agent(self.agent)
        self.trust.append(WriterTrust(self, self.agent_cmd_topic, [writer], on_change=lambda st: self._on_trust(-1, st)))
        self._unresolved = {}  # input -> its newest message while its writer was not resolved yet
        self.pose_subs = [self._trusted_sub(PoseStamped, topics.robot_pose(name),
                                            lambda data, r=r: self._on_pose(r, data), self.trust[r])
                          for r, name in enumerate(self.names)]
        self.agent_sub = self._trusted_sub(TwistStamped, self.agent_cmd_topic, self._on_command, self.trust[-1])
        self.cmd_pub = None  # created once every link is up (_link_up)
        self._held = None
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._link_timer = self.create_timer(LINK_POLL_S, self._link_up, clock=steady)
        self.create_timer(WATCH_S, self._watch, clock=steady)

    def _trusted_sub(self, msg_type, topic: str, callback, trust: WriterTrust):
        def matched(_status):
            trust.check()
            self._link_up()
        sub = self.create_subscription(msg_type, topic, callback, qos.CONTROL, raw=True,
                                       event_callbacks=SubscriptionEventCallbacks(matched=matched))
        trust.attach(sub)
        return sub

    # ------------------------------------------------------------------------------ start-up
    def _link_up(self, _status=None) -> None:
        """The cmd_vel publisher appears only once the world's poses, our agent's commands and the
        readers of our measurements are matched: the world waits for it before its first step."""
        if self.cmd_pub is not None or any(s.get_publisher_count() < 1 for s in (*self.pose_subs, self.agent_sub)) \
                or self.meas_pub.get_subscription_count() < self.need_meas:
            return
        self._link_timer.cancel()
        self.cmd_pub = self.create_publisher(self.out_type, self.cmd_topic, qos.CONTROL,
                                             event_callbacks=PublisherEventCallbacks(matched=self._release))

    def _send(self, data: bytes) -> None:
        """A command to the robot, or held (the newest) until its writer knows its readers."""
        if self.cmd_pub is None or self.cmd_pub.get_subscription_count() < self.need_cmd:
            self._held = data
            return
        self.cmd_pub.publish(data)

    def _release(self, _status=None) -> None:
        if self._held is not None and self.cmd_pub.get_subscription_count() >= self.need_cmd:
            held, self._held = self._held, None
            self.cmd_pub.publish(held)

    # ------------------------------------------------------------------------------ poses
    def _on_trust(self, r: int, state: str) -> None:
        """An input whose new writer was resolved as expected: what came meanwhile is taken now."""
        data = self._unresolved.pop(r, None)
        if state == TRUSTED and data is not None:
            (self._on_command if r < 0 else lambda d: self._on_pose(r, d))(data)

    def _untrusted(self, r: int, topic: str, data: bytes) -> bool:
        """Whether input r's writers are not all expected: the message is held while one is not
        resolved yet (a restarted process's first moments), else dropped."""
        state = self.trust[r].state
        if state == PENDING:
            self._unresolved[r] = data
        elif state != TRUSTED:
            self.drop(topic, raw.Invalid("untrusted"))
        return state != TRUSTED

    def _on_pose(self, r: int, data: bytes) -> None:
        topic = topics.robot_pose(self.names[r])
        if self._untrusted(r, topic, data):
            return
        try:
            ns, position, quaternion = self.pose_codec.decode(data)
            if ns == self.newest[r]:
                return  # the newest again: a step sent again to a restarted agent
            self._check_stamp(ns, r)
        except raw.Invalid as err:
            return self.drop(topic, err)
        self.newest[r], self.arrived[r] = ns, time.monotonic()
        self.newest_step = max(self.newest_step, min(ns, self.last_ns))
        if ns > self.newest_any:
            self.newest_any, self.newest_at = ns, self.arrived[r]
        self.pose[r] = position[:self.m]
        if self.robot.unicycle:
            self.heading[r] = convert.quaternion_yaw(*quaternion)
        elif r == 0:
            self.own_frame = convert.quaternion_to_rotation(_quaternion(quaternion), self.m)
        if self.lost[r]:
            self._found(r)
        if self.lost[0]:
            return self._stop_robot()
        self._try_measure()

    def _check_stamp(self, ns: int, r: int) -> None:
        """Invalid unless ns is on the run's grid (or a warm-up step's) and newer than the robot's newest."""
        if ns < 0:
            raw.check_warmup_stamp(ns, self.rate_hz)
        else:
            raw.check_stamp(ns, self.rate_hz, -1, ns, 0)
        if ns < self.newest[r]:
            raise raw.Invalid("stale", f"stamp {ns} ns, newest {self.newest[r]} ns")

    def _try_measure(self) -> None:
        """The agent's measurement of its robot's newest step, once every neighbour's pose of that
        step is in (or the neighbour is lost: its last pose)."""
        ns = self.newest[0]
        if ns <= self.measured or ns == NEWEST_NONE or ns > self.last_ns:
            return
        late = [r for r in range(1, len(self.names)) if self.newest[r] != ns]
        if any(not self.lost[r] for r in late) or any(self.newest[r] == NEWEST_NONE for r in late):
            return
        self.held_steps += bool(late) and ns >= 0
        self.measured = ns
        frame = rb.heading_rotations(self.heading[:1])[0] if self.robot.unicycle else self.own_frame
        rows = rb.measurement_from_poses(self.robot, self.pose, self.heading, frame)
        self.meas_pub.publish(self.meas_codec.encode(ns, rows.tolist()))

    def _watch(self) -> None:
        """Poses that stopped coming: a robot whose poses lag a newer step's for pose_timeout (a
        world that pauses, as in lockstep, delays every pose alike), or in real time sent none
        for that long, is lost; a lost neighbour is measured at its last pose, a lost own robot
        is stopped."""
        self._leave_at_the_end()
        if self.pose_timeout <= 0:
            return
        now = time.monotonic()
        behind = now - self.newest_at > self.pose_timeout
        for r in range(len(self.names)):
            if self.lost[r] or self.newest[r] == NEWEST_NONE:
                continue
            silent = not self.lockstep and now - self.arrived[r] > self.pose_timeout
            if silent or (behind and self.newest[r] < self.newest_any):
                self._lose(r)
        if self.lost[0]:
            self._stop_robot()
        else:
            self._try_measure()

    def _lose(self, r: int) -> None:
        self.lost[r] = True
        name = self.names[r]
        line = f"no pose of {name} for {self.pose_timeout:g} s: " + (
            "stopping it (zero command)" if r == 0 else "measuring it at its last pose")
        self.get_logger().warning(line)
        self.publish_status(DiagnosticStatus.WARN, f"{topics.POSE_BRIDGE}/{name}/pose", line)
        if r == 0:  # its first zero goes at once
            self.stopped_at = self._last_zero = -math.inf

    def _found(self, r: int) -> None:
        self.lost[r] = False
        name = self.names[r]
        self.get_logger().info(f"the poses of {name} came back")
        self.publish_status(DiagnosticStatus.OK, f"{topics.POSE_BRIDGE}/{name}/pose", "poses again")

    def _stop_robot(self) -> None:
        """A zero command, stamped with the newest step: each new step in lockstep, else every
        stale_zero_period (a real base's watchdog needs one that often to stay stopped)."""
        ns, now = self.newest_step, time.monotonic()
        if ns == NEWEST_NONE or (ns <= self.stopped_at if self.lockstep else now - self._last_zero < self.zero_period):
            return
        self.stopped_at, self._last_zero = ns, now
        self.zero_commands += 1
        self._send(self.out_codec.encode(ns if self.out_codec.stamped else None, (0.0,) * 6))

    _last_zero = -math.inf

    def _leave_at_the_end(self) -> None:
        """Leave the agent's command topic once the run's last command went out, or can no
        longer come (the robot stopped at the run's end); from a timer, never in its callback."""
        self._leaving = self._leaving or (self.lost[0] and self.newest_any > self.last_ns)
        if self._leaving and self.agent_sub is not None:
            self.trust[-1].attach(None)  # nothing more to check
            self.destroy_subscription(self.agent_sub)
            self.agent_sub = None
            self.get_logger().info("the run's last step is done: leaving the agent's commands")

    _leaving = False

    # ------------------------------------------------------------------------------ commands
    def _on_command(self, data: bytes) -> None:
        """The agent's command, forwarded in the robot's body frame; none while the robot is stopped."""
        if self._untrusted(-1, self.agent_cmd_topic, data):
            return
        try:
            ns, u = self.agent_codec.decode(data)
        except raw.Invalid as err:
            return self.drop(self.agent_cmd_topic, err)
        if self.lost[0]:
            return
        values = (u[0], 0.0, 0.0, 0.0, 0.0, u[1]) if self.robot.unicycle else (*u, *(0.0,) * (6 - len(u)))
        self._send(self.out_codec.encode(ns if self.out_codec.stamped else None, values))
        self._leaving = self._leaving or ns >= self.last_ns

    def stats(self) -> dict:
        return {**super().stats(), "held_neighbor_steps": self.held_steps, "pose_zero_commands": self.zero_commands}


def _quaternion(q):
    from geometry_msgs.msg import Quaternion

    return Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])


def main(args=None):
    exit_process(run_node(PoseBridgeNode, args))


if __name__ == "__main__":
    main()
