"""The leader node: it injects n v_d(t) into the leader agent (paper §5, eq. u_single_maneuever).

Like an operator's radio command, it is given the leader's orientation: it reads R_L from
its own pose in /world/poses (in place, raw.PosesCodec.decode_pose) and publishes
R_L^T n v_d(t_k) on /agent_<L>/feedforward, stamped t_k, for every pose message stamped t_k.
It is not part of the decentralized law.

Start-up (docs/conventions.md "Start-up handshake"): its feedforward publisher is created only
once its /world/poses reader knows the world's writer. The leader agent creates its command
publisher only once its feedforward reader knows this writer, and the world starts only once
it has every command publisher: so the world never sends a pose the leader could miss (a
volatile reader that has not matched its writer loses what is sent meanwhile, although the
writer already counts it). A feedforward computed before this writer knows its readers (the
leader agent, a recorder) is held, the newest only, and sent once they are matched: a
subscription made second could miss step 0's poses, and a lockstep run would wait at step 0 for
its start timeout. A /world/poses message it cannot use (not
n poses in frame `world`, undecodable, off the grid, or the leader's own pose non-finite) is
dropped and counted (nodes/base.py); the leader then publishes nothing for that step.
"""
from __future__ import annotations

from geometry_msgs.msg import PoseArray, Quaternion, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
import numpy as np

from ppc_formation_msgs_py import convert, frames, qos, raw, topics

from ..core.errors import ScenarioError
from ..core.scenario import load_scenario
from .base import LINK_POLL_S, PPCNode
from .params import declare, reject_changes
from .spin import NodeFailed, exit_process, run_node
from .teleop_input import CmdVelInput


class LeaderNode(PPCNode):
    def __init__(self, **kwargs):
        super().__init__("leader", **kwargs)
        path = declare(self, "scenario", "", "scenario YAML file with a `leader` section")
        rate = declare(self, "rate_hz", 0.0, "the run's control rate in Hz (0: the scenario's)", min_value=0.0)
        self.need_ff = declare(self, "feedforward_subscribers", 1, "matched subscriptions (the leader agent, a "
                               "recorder) before the leader starts", min_value=1)
        try:
            sc = load_scenario(path).with_overrides(rate_hz=rate or None)
        except ScenarioError as err:
            raise NodeFailed(str(err), code=2) from None
        if sc.leader is None:
            raise NodeFailed(f"{path}: the scenario has no leader", code=2)
        self.teleop = CmdVelInput.from_parameters(self, sc.m)  # /formation/cmd_vel, or None
        reject_changes(self)
        self.sc = sc
        self.agent = sc.leader
        self.frame = frames.agent_frame(self.agent)
        self.pub = self.create_publisher(TwistStamped, topics.feedforward(self.agent), qos.CONTROL)
        self.codec = raw.TwistCodec(self.frame, sc.m)
        # the layout of /world/poses (n poses, frame world): the leader reads its own pose in place
        self.poses = raw.PosesCodec(frames.WORLD, [(0.0, 0.0, 0.0, 1.0)] * sc.n)
        self._quat = self._rot_t = None  # R_L^T, recomputed only when R_L changes
        self._newest = -1
        self.pub = None  # created once the poses reader knows its writer (_link_up)
        self._matched = False  # the feedforward writer knows need_ff readers
        self._held = None  # the newest feedforward computed before that
        self._writer_matched = PublisherEventCallbacks(matched=self._release_held)
        self.poses_sub = self.create_subscription(PoseArray, topics.WORLD_POSES, self._on_poses, qos.STATE, raw=True,
                                                  event_callbacks=SubscriptionEventCallbacks(matched=self._link_up))
        # the matched events drive it; this slow poll is the safety net (as the agent's). A
        # steady-clock timer: with use_sim_time, a ROS-time timer would wait for /clock, which
        # the world publishes only once this link is up
        self._poll = self.create_timer(LINK_POLL_S, self._link_up, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"leader: agent {self.agent}, n = {sc.n}")

    def _link_up(self, _status=None) -> None:
        if self.pub is None and self.poses_sub.get_publisher_count() >= 1:
            self.pub = self.create_publisher(TwistStamped, topics.feedforward(self.agent), qos.CONTROL,
                                             event_callbacks=self._writer_matched)
        self._release_held()

    def _release_held(self, _status=None) -> None:
        if self._matched or self.pub is None or self.pub.get_subscription_count() < self.need_ff:
            return
        self._matched = True
        self._poll.cancel()
        if self._held is not None:
            held, self._held = self._held, None
            self.pub.publish(held)

    def _on_poses(self, data: bytes) -> None:
        try:
            ns, _, quat = self.poses.decode_pose(data, self.agent - 1)
            raw.check_stamp(ns, self.sc.rate_hz, self._newest, ns, 0)  # on the grid and newer
        except raw.Invalid as err:
            return self.drop(topics.WORLD_POSES, err)
        self._newest = ns
        if quat != self._quat:
            self._quat = quat
            self._rot_t = convert.quaternion_to_rotation(Quaternion(x=quat[0], y=quat[1], z=quat[2], w=quat[3]),
                                                         self.sc.m).T
        t = ns / 1e9
        v_d = self.teleop.v_d(t, self.sc.v_d.value) if self.teleop else self.sc.v_d.value(t)
        ff = self._rot_t @ (self.sc.n * v_d)
        if not np.all(np.isfinite(ff)):
            return
        if self._matched:
            self.pub.publish(self.codec.encode(ns, ff))
        else:  # not every reader hears us yet: the newest is sent once they do
            self._held = self.codec.encode(ns, ff)
            self._release_held()


def main(args=None):
    exit_process(run_node(LeaderNode, args))


if __name__ == "__main__":
    main()
