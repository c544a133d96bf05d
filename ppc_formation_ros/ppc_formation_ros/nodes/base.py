"""What every node of ours shares: the done/failure pair that `spin.run_node` waits on, and the
handling of input that must be dropped (docs/reliability.md).

A node never dies of a message. An invalid one (ppc_formation_msgs_py.raw.Invalid) is dropped
and counted per reason; the first drop of each (topic, reason), and then at most one every
`report_period` seconds, is logged and published on /diagnostics as an ERROR naming the topic,
the reason and the count so far. At shutdown the counts (and any node-specific figures) are
written as JSON to the `stats_file` parameter, which the launcher adds up into summary.json.
"""
from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.task import Future

from ppc_formation_msgs_py import qos, topics

from .params import declare
from .spin import NodeFailed

REPORT_PERIOD_S = 1.0
#: The links of the agents and the leader come up on DDS matched events (their _link_up and
#: _release_held); this slow poll is only a safety net. Polling alone (every 10 and 5 ms) cost an
#: idle agent 2.9 % of a core: 50 agents waiting for discovery took 1.4 of this machine's 2 cores
#: from the Discovery Server and the world.
LINK_POLL_S = 0.25


class PPCNode(Node):
    def __init__(self, name: str, diagnostics: bool = True, **kwargs):
        """diagnostics=False: no /diagnostics publisher yet (`publish_diagnostics` makes it)."""
        super().__init__(name, **kwargs)
        self.done = Future()
        self.failure = None
        self.stats_file = declare(self, "stats_file", "", "JSON file written at shutdown with the drop counts "
                                  "(empty: none)")
        self.dropped = Counter()  # reason -> count
        self.dropped_by_topic = Counter()  # (topic, reason) -> count
        self._last_report = {}
        self.diag_pub = None
        if diagnostics:
            self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        """Create the /diagnostics publisher; until then publish_status publishes nothing."""
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)

    def _fail(self, message: str, code: int = 1) -> None:
        if self.failure is None:
            self.failure = NodeFailed(message, code)
            if not self.done.done():
                self.done.set_result(code)

    def _finish(self, code: int = 0) -> None:
        if not self.done.done():
            self.done.set_result(code)

    # ------------------------------------------------------------------------------ bad input
    def drop(self, topic: str, err) -> None:
        """Count an invalid message on `topic` (err: raw.Invalid) and report it, rate-limited."""
        reason = err.reason
        self.dropped[reason] += 1
        self.dropped_by_topic[topic, reason] += 1
        now = time.monotonic()
        key = (topic, reason)
        if now - self._last_report.get(key, -1e9) < REPORT_PERIOD_S:
            return
        self._last_report[key] = now
        count = self.dropped_by_topic[key]
        self.get_logger().error(f"dropped a message on {topic}: {err} ({count} so far for this reason)")
        self.publish_status(DiagnosticStatus.ERROR, f"{self.get_name()}/input{topic}",
                            f"dropped invalid message: {reason}", topic=topic, reason=reason, count=count,
                            detail=str(err))

    def publish_status(self, level, name: str, message: str, stamp=None, **values) -> None:
        if self.diag_pub is None:  # a node without /diagnostics (the lab interface's world)
            return
        arr = DiagnosticArray()
        if stamp is not None:
            arr.header.stamp = stamp
        st = DiagnosticStatus(level=level, name=name, hardware_id=self.get_fully_qualified_name(), message=message)
        st.values = [KeyValue(key=k, value=f"{v:.9g}" if isinstance(v, float) else str(v)) for k, v in values.items()]
        arr.status.append(st)
        self.diag_pub.publish(arr)

    # ------------------------------------------------------------------------------ shutdown
    def stats(self) -> dict:
        """What this node reports to the launcher; subclasses add their own figures."""
        return {"dropped_messages": dict(self.dropped)}

    def on_shutdown(self) -> None:
        if self.stats_file:
            path = Path(self.stats_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self.stats()))
            tmp.replace(path)
