"""The recorder node: every topic of the system, discovered from the graph, to a rosbag2 bag.

It subscribes with `raw=True` and writes the CDR bytes as received, never re-encoded. Its
subscriptions are a `Tap` (nodes/tap.py): no executor wakes for each message; every
`drain_period` a timer takes everything received since, in the order of receipt.
- log_time = the receive time on the sim clock. The recorder keeps that clock itself, from the
  /clock messages it records: a message is logged at the newest /clock received before it, or
  at its own header stamp if that is later, by at most `stamp_lead` (/clock goes at 100 Hz of
  sim time). A message of lockstep step k is logged at t_k, or at the tick it came after
  (docs/bags.md), and a bag of a lockstep run replays at sim-time pace, whatever the
  wall-clock speed of the run was;
- publish_time = the DDS source timestamp (wall clock), as rosbag2 records it.
Queues are KEEP_ALL, so nothing is dropped while the writer catches up. Every `flush_period`
it finishes the current chunk, so a hard kill loses at most the last period (bag/reader.recover).

Lost messages are counted, never silent. The writers keep the last 100 samples
(ppc_formation_msgs_py.qos), so a recorder that fell further behind (a loaded machine, or a
control loop at a real-time priority above its own) misses what they no longer hold. Each
writer numbers its samples 1, 2, ...: on a topic with one writer, a jump in those numbers is
that many messages lost. A topic whose numbers ever go back has had several writers (a restarted
agent, /rosout, a rogue node); its numbers say nothing, so it is not judged. At the end the
recorder names each topic that lost messages, and exits 1: the bag is not the run's whole record.

Start-up: it subscribes first to every topic it is told to expect, and only when those are
matched to the world's topics (/clock, /world/poses, /agent_<i>/neighbors); the world waits for
that, so the first step is recorded. It stops by itself once it has seen `end_topic` (default
/world/poses) stamped `end_stamp_ns` and no message for `quiet_period`, and each of `final_stamps`
delivered its last step (at most `drain_timeout`; a topic whose writers all left, or whose newest
message is older than that last step by more than `stopped_writer_lag` of sim time, is not waited
for), or on SIGINT/SIGTERM; either way it closes the bag and writes metadata.yaml.
"""
from __future__ import annotations

import json
import struct
import sys
import time
from pathlib import Path

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Empty

from ppc_formation_msgs_py import qos, raw, topics

from ..bag.info import lost_line
from ..bag.qos_yaml import profile_dict
from ..bag.schema import message_class as get_message
from ..bag.writer import BagWriter
from .params import Param, declare_table, reject_changes
from .spin import exit_process, run_node, run_nodes
from .tap import Tap

#: s without messages, once the end is seen and every final stamp delivered, before the recorder
#: stops: the run's own topics are waited for by `final_stamps`, so this only lets in what trails
#: them (the world's last log line came 2 ms after its last /world/poses).
QUIET_PERIOD_S = 0.1
#: how many subscriptions one drain may visit per `drain_period`: an empty take costs a few
#: microseconds, so with hundreds of topics the drains are spaced out (each costs as much)
SUBS_PER_DRAIN_PERIOD = 25


PARAMETERS = (
    Param("output", "", "bag directory to create"),
    Param("expect_topics", [""], "topics to be subscribed before the world's"),
    Param("world_topics", [""], "the world's topics (subscribed last)"),
    Param("end_stamp_ns", -1, "stop after a message on end_topic with this header stamp (-1: never)"),
    Param("end_topic", topics.WORLD_POSES, "the topic whose stamp ends the recording"),
    Param("quiet_period", QUIET_PERIOD_S, "s without messages before stopping at the end"),
    Param("final_stamps", [""], "TOPIC=NS: also wait, before stopping, until each of these topics delivered its "
          "message stamped NS (a run's last step): repairs of samples lost on the way arrive only with the "
          "writer's next heartbeat"),
    Param("drain_timeout", 30.0, "s after the end at most, waiting for final_stamps"),
    Param("stopped_writer_lag", 1.0, "s of sim time: a final_stamps topic whose newest message is older than its "
          "final stamp by more had a writer that stopped during the run (an agent killed under --on-agent-exit "
          "stop): it is not waited for", min_value=0.0),
    Param("flush_period", 1.0, "s between chunk flushes", min_value=0.01),
    Param("stamp_lead", 0.05, "s of sim time a message's stamp may be ahead of the newest /clock and still be its "
          "log_time (a rogue stamp cannot move the bag's end)", min_value=0.0),
    Param("drain_period", 0.005, "s between takes of what was received (with many topics, a multiple of it)",
          min_value=0.0005),
    Param("stats_file", "", "JSON file written at the end: bag_lost_messages, the messages lost per topic (the "
          "launcher adds them to summary.json)"),
    Param("scenario", "", "scenario YAML, stored in the bag"),
    Param("run", "{}", "JSON run description, stored in the bag"),
)


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("recorder", **kwargs)
        self.done = Future()
        self.failure = None
        p = declare_table(self, PARAMETERS)
        out, finals, scenario_file, run_json = p.output, p.final_stamps, p.scenario, p.run
        self.expect = set(p.expect_topics or []) - {""}
        self.world_topics = set(p.world_topics) - {""}
        self.end_ns, self.end_topic, self.quiet = p.end_stamp_ns, p.end_topic, p.quiet_period
        self.pending = {t: int(ns) for t, _, ns in (f.partition("=") for f in finals if f)}
        self.drain_timeout, self.drain_period, self.stats_file = p.drain_timeout, p.drain_period, p.stats_file
        self.stopped_lag_ns = int(round(p.stopped_writer_lag * 1e9))
        flush = p.flush_period
        self.lead_ns = int(round(p.stamp_lead * 1e9))
        reject_changes(self)
        self.writer = BagWriter(Path(out))
        if scenario_file:
            self.writer.add_run_metadata(Path(scenario_file).read_text(), json.loads(run_json))
        self.tap = Tap(self, "recorder_tap")
        self.subs = self.tap.subs
        self.forward = None  # called with each drain's messages once written (with_markers)
        self.stamped = {}  # topic -> whether its type leads with a std_msgs/Header
        self.sim_ns = 0  # the newest /clock received (the recorder's sim clock)
        self.received = 0
        self.warmup_messages = 0  # left out of the bag: stamped before t = 0 (nodes/warmup.py)
        self._last_rx = time.monotonic()
        self._seen_end = False
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.05, self._discover, clock=self._steady)
        self.create_timer(flush, self.writer.flush, clock=self._steady)
        self.create_timer(0.1, self._maybe_finish, clock=self._steady)
        self.create_timer(self.drain_period, self._drain, clock=self._steady)
        self._drain_ticks = 0
        self._ready = None
        self._end_seen_at = None
        self._others_ready = False
        self._ticks = 0
        self.last_seq = {}  # topic -> the newest publication sequence number taken
        self.newest_stamp = {}  # topic -> the newest header stamp taken (stamped topics)
        self.seq_lost = {}  # topic -> messages its writer numbered but we never got
        self.several_writers = set()  # topics whose sequence numbers went back (not judged)

    def _qos_for(self, infos) -> QoSProfile:
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,
                          reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)

    def _discover(self) -> None:
        """Every 50 ms until the world may start, then every 0.5 s (late topics such as
        /diagnostics): with hundreds of topics, asking the graph costs milliseconds."""
        self._ticks += 1
        if self._ready is not None and self._ticks % 10:
            return
        if not self._others_ready:
            self._others_ready = self.expect <= set(self.subs) and all(
                self.subs[t].get_publisher_count() >= 1 for t in self.expect)
        others_ready = self._others_ready
        if (self._ready is None and others_ready and self.world_topics <= set(self.subs)
                and all(self.subs[t].get_publisher_count() >= 1 for t in self.world_topics)):
            # our readers know the world's writers: only now may the world's first step go out
            # (its writers matching us is not enough: a volatile reader that has not matched
            # yet loses what is sent meanwhile; seen with a Discovery Server at n = 100)
            self._ready = self.create_publisher(Empty, topics.RECORDER_READY, 1)
        for name, types in self.get_topic_names_and_types():
            if name in self.subs or (name in self.world_topics and not others_ready):
                continue
            infos = [i for i in self.get_publishers_info_by_topic(name) if i.node_name != self.get_name()]
            if not infos:
                continue
            type_name = types[0]
            self.writer.add_topic(name, type_name, [profile_dict(i.qos_profile) for i in infos],
                                  str(infos[0].topic_type_hash))
            msg_type = get_message(type_name)
            self.stamped[name] = _leads_with_header(msg_type)
            self.tap.subscribe(msg_type, name, self._qos_for(infos))

    def _drain(self) -> None:
        """Write everything received since the last drain, in the order of receipt."""
        self._drain_ticks += 1
        if self._drain_ticks % (1 + len(self.subs) // SUBS_PER_DRAIN_PERIOD):
            return
        taken = self.tap.drain()
        if not taken:
            return
        pending, stamped, write = self.pending, self.stamped, self.writer.write
        last_seq, lost, newest = self.last_seq, self.seq_lost, self.newest_stamp
        for _, topic, data, source_ns, seq in taken:
            before = last_seq.get(topic)
            if before is not None and seq != before + 1:
                if seq > before:
                    lost[topic] = lost.get(topic, 0) + seq - before - 1
                else:
                    self.several_writers.add(topic)
            last_seq[topic] = seq
            stamp = _stamp(data) if stamped[topic] or topic == topics.CLOCK else -1
            if stamp < 0 and stamped[topic]:
                self.warmup_messages += 1  # the real-time warm-up before t = 0 is not part of the run
                continue
            if topic == topics.CLOCK:
                self.sim_ns = max(self.sim_ns, stamp)  # rosgraph_msgs/Clock is a Time alone
            sim = self.sim_ns
            write(topic, data, max(sim, min(stamp, sim + self.lead_ns)), source_ns)
            final = pending.get(topic)
            if final is not None:
                newest[topic] = max(stamp, newest.get(topic, -1))
                if stamp >= final:
                    del pending[topic]
            if topic == self.end_topic and self.end_ns >= 0 and not self._seen_end:
                self._seen_end = stamp >= self.end_ns
        self.received += len(taken)
        self._last_rx = time.monotonic()
        if self.forward is not None:
            self.forward(taken)

    def _maybe_finish(self) -> None:
        if not self._seen_end or self.done.done() or time.monotonic() - self._last_rx <= self.quiet:
            return
        if self.pending and (gone := [t for t in sorted(self.pending) if self._stopped(t)]):
            # a writer that left or stopped without its last step (an agent killed under
            # --on-agent-exit stop) sends nothing more: its topics are not waited for (they
            # waited drain_timeout, then DDS's 20 s lease for a dead writer to leave)
            self.get_logger().info(f"not waiting for the last message of {len(gone)} topics whose writers left "
                                   f"or stopped during the run (e.g. {gone[:3]})")
            for t in gone:
                del self.pending[t]
        if self.pending:
            if self._end_seen_at is None:
                self._end_seen_at = time.monotonic()
            if time.monotonic() - self._end_seen_at < self.drain_timeout:
                return
            self.get_logger().warning(f"stopping without the last message of {len(self.pending)} topics "
                                      f"(e.g. {sorted(self.pending)[:3]}) after {self.drain_timeout:g} s")
        lost = self.lost_messages()
        if lost:
            self.get_logger().error(lost_line(lost, qos.CONTROL.depth))
        self.done.set_result(1 if lost else 0)

    def _stopped(self, topic: str) -> bool:
        """Its writers left, or its newest message is older than its last step by more than a
        live writer can lag (`stopped_writer_lag`)."""
        return (self._writers(topic) == 0
                or self.newest_stamp.get(topic, -1) < self.pending[topic] - self.stopped_lag_ns)

    def _writers(self, topic: str) -> int:
        sub = self.subs.get(topic)
        return sub.get_publisher_count() if sub is not None else self.count_publishers(topic)

    def lost_messages(self) -> dict:
        """{topic: messages lost} of the topics with one writer that lost any (module docstring)."""
        return {t: n for t, n in sorted(self.seq_lost.items()) if n and t not in self.several_writers}

    def on_shutdown(self) -> None:
        """Close the bag: the end of the MCAP file and metadata.yaml (also after SIGINT/SIGTERM),
        with everything received until then."""
        self._drain_ticks = -1  # the next drain runs whatever the tick
        self.forward = None  # what the markers would draw now could not be recorded any more
        self._drain()
        self.writer.close()
        lost = self.lost_messages()
        if self.stats_file:
            path = Path(self.stats_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"bag_lost_messages": lost}))
        print(f"[recorder] {self.writer.count} messages on {len(self.writer.topics)} topics -> "
              f"{self.writer.directory}" + (f"; {lost_line(lost, qos.CONTROL.depth)}" if lost else ""), flush=True)
        # last: destroying rclpy entities is what can hang (nodes/spin.py), and this runs unguarded
        self.tap.destroy()


def _stamp(data: bytes) -> int:
    """The header stamp of a stamped message's bytes, read in place (deserializing a
    /world/poses message for it cost 47 us a step); -1 for bytes too short to hold one (a rogue
    publisher's: recorded as they are, never the run's end)."""
    try:
        return raw.stamp_ns(data)
    except struct.error:
        return -1


def _leads_with_header(msg_type) -> bool:
    """Whether a message type's first field is a std_msgs/Header (its stamp leads the CDR body)."""
    first = msg_type.SLOT_TYPES[0] if msg_type.SLOT_TYPES else None
    return getattr(first, "namespaces", None) == ["std_msgs", "msg"] and getattr(first, "name", None) == "Header"


def with_markers():
    """(recorder factory, markers factory) for one process: the markers node draws from the
    poses and edge views the recorder takes, with no readers of them of its own. As a process of its
    own it cost a recorded lockstep pentagon about 15 % of its steps per second; beside the
    recorder with readers of its own, 4-14 % more (docs/performance.md): each reader of a
    reliable writer is one more to deliver to, acknowledge and wait for."""
    from .markers import MarkersNode

    built = []

    def recorder():
        built.append(RecorderNode())
        return built[-1]

    def markers():
        node = MarkersNode(listen=False)
        built[-1].forward = node.take
        return node

    return recorder, markers


def main(args=None):
    """`--markers`: the markers node rides in this process (the launcher's way for a recorded
    run), fed by the recorder (with_markers)."""
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if args is None else args
    if "--markers" in remove_ros_args(argv):
        recorder, markers = with_markers()
        exit_process(run_nodes([recorder], argv, companions=[markers]))
    exit_process(run_node(RecorderNode, args))


if __name__ == "__main__":
    main()
