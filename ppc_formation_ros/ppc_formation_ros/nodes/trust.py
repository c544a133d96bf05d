"""Who may write a control topic (docs/reliability.md "Threat model").

A reader trusts its topic only while every writer it has matched belongs to one of the nodes
expected there (the world on /agent_<i>/neighbors, agent i on /agent_<i>/cmd_vel, the leader on
the feedforward). DDS matches a writer before it delivers any of its samples, so the check runs on
the reader's matched event, before the new writer's data can count. A writer whose node the graph
does not know yet is `pending` (held, not reported) for at most RESOLVE_S, then foreign: a process
that is not a ROS node never gets a name. A restarted node's new writer resolves to that node's
name and is expected; its dead predecessor is too, until DDS drops it.
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks

UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"
RESOLVE_S = 1.0  # how long a writer of a node the graph does not know yet may stay unresolved
RECHECK_S = 0.01  # how often an untrusted topic's writers are looked at again

TRUSTED, PENDING, FOREIGN = "trusted", "pending", "foreign"


def node_of(info) -> str:
    """A graph endpoint's fully qualified node name ("/agent_1/agent"), or UNKNOWN_NODE."""
    if info.node_name == UNKNOWN_NODE:
        return UNKNOWN_NODE
    ns = info.node_namespace.rstrip("/")
    return f"{ns}/{info.node_name}"


class WriterTrust:
    """The trust of one subscription's topic. Pass `callbacks` as the subscription's
    event_callbacks, then `attach` the subscription; `on_change(state)` is called on every change
    of `state` (TRUSTED, PENDING or FOREIGN)."""

    def __init__(self, node, topic: str, expected, on_change=None):
        self.node, self.topic, self.expected = node, topic, frozenset(expected)
        self.on_change = on_change
        self.state = TRUSTED
        self.most_foreign = 0  # the most writers from unexpected nodes matched at once
        self.sub = None
        self._matched = 0  # the subscription's matched writers when last checked
        self.joined = 0  # the writers that matched since the start (a restarted process is a new one)
        self._unknown_since = None
        self._timer = None
        self.callbacks = SubscriptionEventCallbacks(matched=lambda _status: self.check())

    def attach(self, subscription) -> None:
        self.sub = subscription

    @property
    def trusted(self) -> bool:
        return self.state == TRUSTED

    def still_trusted(self) -> bool:
        """`trusted`, checked again if the topic matched a writer since: a writer's samples can
        reach the executor before its matched event does (another DDS thread), never before the
        reader counts it (1.7 us a call)."""
        if self.state == TRUSTED and self.sub is not None and self.sub.get_publisher_count() > self._matched:
            self.check()
        return self.state == TRUSTED

    def check(self) -> str:
        """Look at the topic's writers now; the state."""
        if self.sub is None:
            return self.state
        matched = self.sub.get_publisher_count()
        self.joined += max(0, matched - self._matched)
        self._matched = matched
        writers = self.node.get_publishers_info_by_topic(self.topic)
        own = sum(node_of(w) in self.expected for w in writers)
        named = sorted({node_of(w) for w in writers} - self.expected - {UNKNOWN_NODE})
        unknown = sum(node_of(w) == UNKNOWN_NODE for w in writers)
        # a matched writer the graph does not list yet is as unknown as one it lists without a node
        unknown = max(unknown, self.sub.get_publisher_count() - own - len(named))
        foreign = len(named) + unknown
        if foreign == 0:
            self._unknown_since = None
            return self._set(TRUSTED, [])
        if not named:
            now = time.monotonic()
            self._unknown_since = self._unknown_since or now
            if now - self._unknown_since < RESOLVE_S:
                return self._set(PENDING, [])
        self.most_foreign = max(self.most_foreign, foreign)
        return self._set(FOREIGN, named + [f"{unknown} writer(s) of no ROS node"] * bool(unknown))

    def _set(self, state: str, names: list[str]) -> str:
        if state != TRUSTED and self._timer is None:  # looked at again until trusted
            self._timer = self.node.create_timer(RECHECK_S, self.check, clock=Clock(clock_type=ClockType.STEADY_TIME))
        elif state == TRUSTED and self._timer is not None:
            self.node.destroy_timer(self._timer)
            self._timer = None
        if state == self.state:
            return state
        old, self.state = self.state, state
        self._report(old, names)
        if self.on_change is not None:
            self.on_change(state)
        return state

    def _report(self, old: str, names: list[str]) -> None:
        if self.state == FOREIGN:
            who = ", ".join(names)
            self.node.get_logger().error(f"{self.topic}: a writer of an unexpected node ({who}): not trusting it")
            self.node.publish_status(DiagnosticStatus.ERROR, f"{self.node.get_name()}/trust{self.topic}",
                                     "foreign writer: topic not trusted", topic=self.topic, writers=who)
        elif self.state == TRUSTED and old == FOREIGN:
            self.node.get_logger().info(f"{self.topic}: only expected writers again: trusting it")
            self.node.publish_status(DiagnosticStatus.OK, f"{self.node.get_name()}/trust{self.topic}",
                                     "only expected writers: topic trusted", topic=self.topic)
