"""The markers node: the formation for RViz and Foxglove, on /formation/markers (MarkerArray,
frame `world`), from /world/poses and the agents' /agent_<i>/edges. The agents are untouched.

- Agents are spheres (diameter 2 r_si) with their ids as text.
- Each edge (i, j) is a line coloured by its funnel margin (`convert.margin_rgba`: green at the
  funnel's centre, yellow, red at the bound, magenta outside), as agent min(i, j) sees it.
- The target shape is a translucent ghost, aligned to the current formation by the proper
  rotation and translation of least squares (core/alignment.py).

Rate limit: at most `rate_hz` MarkerArrays per second of sim time (the messages' stamps). It
publishes the first step t_k >= the previous one + 1/rate_hz whose pose and edge views have all
arrived, so a lockstep run gives the same markers on every run. A step whose views have not all
arrived when poses `VIEW_WAIT_S` of sim time newer have is drawn with those it has, the other
edges grey: an agent that stopped (killed under --on-agent-exit stop) sends no more views, and
before, the markers stopped for good and kept every later pose. Messages are taken raw and
only the chosen steps are deserialized, so the node keeps up with a 1 kHz lockstep run.

Bad input (docs/reliability.md): like every node of ours, it never dies of a message. A pose
or edge view whose bytes hold no stamp, or whose stamp is off the run's grid or more than
`STAMP_LEAD_S` of sim time ahead of its clock, is dropped at once; one that fails to decode
when its step is drawn (malformed, wrong frame, size or layout, a missing edge, non-finite) is
dropped then: a bad pose skips its step, a bad view leaves its edges grey. Each drop is
counted per reason, reported on /diagnostics and written to `stats_file` (nodes/base.py).
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from ppc_formation_msgs_py import convert, frames, qos, raw, topics

from ..core import robots as rb
from ..core.alignment import align_target
from ..core.errors import ScenarioError
from ..core.scenario import load_scenario
from .base import PPCNode
from .params import declare, reject_changes
from .spin import NodeFailed, exit_process, run_node
from .tap import Tap

DRAIN_PERIOD_S = 0.01  # wall s between takes of what was received
VIEW_WAIT_S = 0.25  # sim s a step waits for its edge views before it is drawn without the missing ones
STAMP_LEAD_S = 1.0  # sim s a message's stamp may be ahead of the node's clock (/clock goes at 100 Hz)


class MarkersNode(PPCNode):
    def __init__(self, listen: bool = True, **kwargs):
        """listen=False: no subscriptions of its own; what it draws from is handed to `take` by
        a recorder in the same process, which hears those topics anyway (nodes/recorder.py)."""
        super().__init__("markers", **kwargs)
        path = declare(self, "scenario", "", "scenario YAML file (the edges, the target shape and the radii)")
        rate = declare(self, "rate_hz", 20.0, "at most this many MarkerArrays per second of sim time",
                       min_value=0.001)
        control_rate = declare(self, "control_rate_hz", 0.0, "the run's control rate, the grid of the stamps "
                               "(0: the scenario file's)", min_value=0.0)
        model = declare(self, "robot_model", "", "the robot model (empty: the scenario's)")
        d = declare(self, "projection_distance", 0.0, "a unicycle's d, m (0: the scenario's)", min_value=0.0)
        lab = declare(self, "interface", "ours", "ours (/world/poses) or lab (each robot's /<robot>/pose)") == "lab"
        reject_changes(self)
        try:
            sc = load_scenario(path).with_overrides(rate_hz=control_rate or None, robot_model=model or None,
                                                    projection_distance=d or None)  # the run's, not the file's
        except ScenarioError as err:
            raise NodeFailed(str(err), code=2) from None
        self.sc = sc
        self.period_ns = int(round(1e9 / rate))
        self.view_wait_ns = int(round(VIEW_WAIT_S * 1e9))
        self.lead_ns = int(round(STAMP_LEAD_S * 1e9))
        self.edges = list(sc.formation.edges)
        self.agents = sorted({i for i, _ in self.edges})
        # each agent's view: its neighbours' records, in its own frame (nodes/agent.py)
        self.view_codecs = {i: raw.CloudCodec(frames.agent_frame(i), convert.EDGE_FIELDS,
                                              len(sc.formation.neighbors(i))) for i in self.agents}
        self.next_due = 0
        self.poses: dict[int, bytes] = {}
        self.views: dict[int, dict[int, bytes]] = {}
        self.published = 0
        self._warm_up()
        self.pub = self.create_publisher(MarkerArray, topics.FORMATION_MARKERS, qos.MARKERS)
        # taken in batches (nodes/tap.py): woken for each of them, the node cost a sixth of the
        # machine in a 1 kHz lockstep run, to draw 20 steps a second
        self.handlers = {topics.edges(i): (lambda data, a=i: self._on_edges(a, data)) for i in self.agents}
        self.handlers[topics.WORLD_POSES] = self._on_poses
        self.lab = LabPoses(sc, self._on_poses) if lab else None
        if lab:
            self.handlers.update({topics.robot_pose(name): (lambda data, a=a: self._on_robot_pose(a, data))
                                  for a, name in enumerate(sc.names)})
        self.tap = Tap(self, "markers_tap") if listen else None
        if listen:
            for topic in self.handlers:
                kind = (PoseArray if topic == topics.WORLD_POSES else PointCloud2 if topic.endswith(topics.EDGES)
                        else PoseStamped)
                self.tap.subscribe(kind, topic, qos.CONTROL if kind is PoseStamped else qos.STATE)
            self.create_timer(DRAIN_PERIOD_S, self._drain, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"markers: {sc.n} agents, {len(self.edges)} edges, at most {rate:g} Hz of sim time")

    def _warm_up(self) -> None:
        """Run the whole pipeline once before subscribing: the first call imports and builds
        what later calls reuse, and a node blocked that long during a run would lose messages."""
        from rclpy.serialization import serialize_message

        q = self.sc.formation.q_star
        msg = convert.poses_to_msg(convert.time_to_stamp(0.0), frames.WORLD, q, [np.eye(self.sc.m)] * self.sc.n)
        _, q, _ = raw.decode_poses(serialize_message(msg), self.sc.n, self.sc.m, frames.WORLD)
        for a, codec in self.view_codecs.items():
            ids = self.sc.formation.neighbors(a)
            zeros = np.zeros(len(ids))
            view = convert.edges_to_msg(msg.header.stamp, frames.agent_frame(a), ids, zeros, zeros, zeros, zeros)
            codec.decode(serialize_message(view))  # the slow path: a view whose bytes we did not build
        convert.markers_to_msg(msg.header.stamp, frames.WORLD, q, self.sc.r_s, self.edges, np.zeros(len(self.edges)),
                               align_target(self.sc.formation.q_star, q), self.edges)

    def _drain(self) -> None:
        self.take(self.tap.drain())

    def take(self, taken) -> None:
        """Handle messages taken from a Tap (nodes/tap.py), in the order of receipt: ours, or a
        recorder's, of which those on topics we do not draw from are passed over."""
        handlers = self.handlers
        self._batch_now_ns = self.get_clock().now().nanoseconds  # once a batch: per message, 5 % of a recorder
        try:
            for t in taken:
                handler = handlers.get(t.topic)
                if handler is None:
                    continue
                try:
                    handler(t.data)
                except Exception as err:  # a bad message we did not foresee: dropped all the same
                    self.drop(t.topic, raw.Invalid("malformed", f"{type(err).__name__}: {err}"[:200]))
        finally:
            self._batch_now_ns = None

    _batch_now_ns = None  # the sim clock for the batch being taken

    def _stamp(self, topic: str, data: bytes) -> int | None:
        """The stamp of a pose or view as it arrives, or None once it is dropped."""
        try:
            try:
                ns = convert.stamp_ns_from_cdr(data)
            except ValueError as err:
                raise raw.Invalid("malformed", str(err)) from None
            now = self._batch_now_ns if self._batch_now_ns is not None else self.get_clock().now().nanoseconds
            raw.check_stamp(ns, self.sc.rate_hz, -1, now, self.lead_ns)
        except raw.Invalid as err:
            self.drop(topic, err)
            return None
        return ns

    def _on_poses(self, data: bytes) -> None:
        if (ns := self._stamp(topics.WORLD_POSES, data)) is None:
            return
        if ns >= self.next_due:
            self.poses[ns] = data
            self._try_publish(ns)
        # steps still waiting for a view when this much newer poses came: drawn as they are
        while self.poses and (oldest := min(self.poses)) <= ns - self.view_wait_ns:
            self._publish(oldest)

    def _on_robot_pose(self, a: int, data: bytes) -> None:
        """The lab interface: one robot's pose, gathered into the step's poses (LabPoses)."""
        topic = topics.robot_pose(self.sc.names[a])
        if self._stamp(topic, data) is None:
            return
        try:
            self.lab.take(a, data)
        except raw.Invalid as err:
            self.drop(topic, err)

    def _on_edges(self, agent: int, data: bytes) -> None:
        if (ns := self._stamp(topics.edges(agent), data)) is None:
            return
        if ns >= self.next_due:
            self.views.setdefault(ns, {})[agent] = data
            self._try_publish(ns)

    def _try_publish(self, ns: int) -> None:
        if ns in self.poses and len(self.views.get(ns, {})) == len(self.agents):
            self._publish(ns)

    def _publish(self, ns: int) -> None:
        """Draw step ns from its poses and the edge views that arrived; then prune."""
        views = self.views.pop(ns, {})
        try:
            _, q, rot = raw.decode_poses(self.poses.pop(ns), self.sc.n, self.sc.m, frames.WORLD)
        except raw.Invalid as err:  # the step is not drawn; the next one may be
            return self.drop(topics.WORLD_POSES, err)
        bodies = headings = None
        if self.sc.robot.unicycle:  # a unicycle's pose is its body; the edges join its point ahead
            bodies, headings = q, np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
            q = rb.points(self.sc.robot, bodies, headings)
        margins = {}  # (i, j) -> agent i's margin for it
        for a, data in views.items():
            try:
                margins.update(self._view_margins(a, data))
            except raw.Invalid as err:  # its edges are drawn grey
                self.drop(topics.edges(a), err)
        # edge (i, j), i < j, is drawn from agent i's view of it
        unknown = [k for k, e in enumerate(self.edges) if e not in margins]
        try:
            with np.errstate(all="ignore"):
                ghost = align_target(self.sc.formation.q_star, q)
            if not np.all(np.isfinite(ghost)):
                raise ValueError("the aligned target is not finite")
        except (ValueError, np.linalg.LinAlgError) as err:  # finite but absurd positions (1e308)
            return self.drop(topics.WORLD_POSES, raw.Invalid("non_finite", str(err)))
        self.pub.publish(convert.markers_to_msg(convert.ns_to_stamp(ns), frames.WORLD, q, self.sc.r_s, self.edges,
                                                [margins.get(e, float("nan")) for e in self.edges], ghost,
                                                self.edges, unknown=unknown, bodies=bodies, headings=headings))
        self.published += 1
        self.next_due = ns + self.period_ns
        self.poses = {s: d for s, d in self.poses.items() if s >= self.next_due}
        self.views = {s: v for s, v in self.views.items() if s >= self.next_due}

    def _view_margins(self, agent: int, data: bytes) -> dict:
        """{(agent, j): margin} of agent's view for its edges to larger ids, validated."""
        _, rec = self.view_codecs[agent].decode(data)
        ids = [int(j) for j in rec["id"]]
        raw.check_neighbor_ids(ids, self.sc.formation.neighbors(agent))
        if not np.all(np.isfinite(rec["margin"])):
            raise raw.Invalid("non_finite")
        return {(agent, j): float(m) for j, m in zip(ids, rec["margin"]) if j > agent}

    def on_shutdown(self) -> None:
        super().on_shutdown()
        if self.tap is not None:
            self.tap.destroy()
        print(f"[markers] published {self.published} MarkerArrays", flush=True)


class LabPoses:
    """The lab interface's poses, one topic per robot, gathered into /world/poses' layout: a step
    goes on once every robot's pose of it is in, or, for a robot whose poses stopped (the motion
    capture lost it), once poses VIEW_WAIT_S of sim time newer came, with its last pose."""

    def __init__(self, sc, emit):
        self.n, self.emit = sc.n, emit
        self.codec = raw.PoseStampedCodec(frames.WORLD)
        self.array = raw.PosesCodec(frames.WORLD, [(0.0, 0.0, 0.0, 1.0)] * sc.n)
        self.last = [None] * sc.n  # each robot's newest (position, quaternion)
        self.steps: dict[int, dict] = {}
        self.wait_ns = int(round(VIEW_WAIT_S * 1e9))

    def take(self, a: int, data: bytes) -> None:
        ns, position, quaternion = self.codec.decode(data)  # Invalid: the caller drops it
        self.last[a] = (position, quaternion)
        self.steps.setdefault(ns, {})[a] = self.last[a]
        for s in sorted(self.steps):
            got = self.steps[s]
            if len(got) < self.n and not (s <= ns - self.wait_ns and all(x is not None for x in self.last)):
                continue
            del self.steps[s]
            poses = [got.get(r, self.last[r]) for r in range(self.n)]
            self.emit(self.array.encode(s, np.array([p for p, _ in poses]), np.array([o for _, o in poses])))


def main(args=None):
    exit_process(run_node(MarkersNode, args))


if __name__ == "__main__":
    main()
