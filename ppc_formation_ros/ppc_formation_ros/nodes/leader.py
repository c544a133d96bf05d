"""The leader node: it injects n v_d(t) into the leader agent (paper §5, eq. u_single_maneuever).

Like an operator's radio command, it is given the leader's orientation: it reads R_L from
/world/poses and publishes R_L^T n v_d(t_k) on /agent_<L>/feedforward, stamped t_k, for every
pose message stamped t_k. It is not part of the decentralized law. Its /world/poses
subscription is created only once the feedforward link is matched, so a world that waits for
its poses subscriber knows the leader's link is up.
"""
from __future__ import annotations

import sys

from geometry_msgs.msg import PoseArray, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future

from ppc_formation_msgs_py import convert, frames, qos, topics

from ..core.errors import ScenarioError
from ..core.scenario import load_scenario
from .params import declare, reject_changes
from .spin import NodeFailed, run_node
from .teleop_input import CmdVelInput


class LeaderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("leader", **kwargs)
        self.done = Future()
        self.failure = None
        path = declare(self, "scenario", "", "scenario YAML file with a `leader` section")
        try:
            sc = load_scenario(path)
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
        # a steady-clock timer: with use_sim_time, a ROS-time timer would wait for /clock, which
        # the world publishes only once this link is up
        self._wait = self.create_timer(0.02, self._subscribe_when_matched, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"leader: agent {self.agent}, n = {sc.n}")

    def _subscribe_when_matched(self) -> None:
        if self.pub.get_subscription_count() >= 1:
            self._wait.cancel()
            self.create_subscription(PoseArray, topics.WORLD_POSES, self._on_poses, qos.STATE)

    def _on_poses(self, msg: PoseArray) -> None:
        t = convert.stamp_to_time(msg.header.stamp)
        r = convert.quaternion_to_rotation(msg.poses[self.agent - 1].orientation, self.sc.m)
        v_d = self.teleop.v_d(t, self.sc.v_d.value) if self.teleop else self.sc.v_d.value(t)
        ff_world = self.sc.n * v_d
        self.pub.publish(convert.vector_to_twist(msg.header.stamp, self.frame, r.T @ ff_world))


def main(args=None):
    sys.exit(run_node(LeaderNode, args))


if __name__ == "__main__":
    main()
