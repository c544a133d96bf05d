"""/formation/markers in a recorded bag: decoded by rosbags from the bag's own schemas, rate
limited in sim time, spheres at the true positions, edge colours that follow the funnel margins
of trajectory.npz (inside -> outside), and the ghost a rigid copy of the target on the formation."""
import re

import numpy as np
import pytest

from conftest import CONFIG
from ros_helpers import lingering_readers
from ppc_formation_msgs_py.convert import MARGIN_FULL, margin_rgba

pytestmark = pytest.mark.ros

RATE_HZ, DURATION = 100.0, 3.0


@pytest.fixture(scope="module")
def naive_run(tmp_path_factory):
    """The conventional law keeps no funnel: its margins cover inside and outside, and its edges
    stay in the law's domain (ppc_exact at 100 Hz leaves that too, and the world stops the run)."""
    from ppc_formation_ros.core.scenario import load_scenario
    from ppc_formation_ros.launcher import run_formation

    out = tmp_path_factory.mktemp("markers")
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", law="conventional", rate_hz=RATE_HZ,
                                                                duration=DURATION)
    res = run_formation(sc, "lockstep", out, plots=False, record=True, report=lambda m: None)
    assert res.exit_code == 0, res.messages
    return sc, out


def test_a_recorded_run_ends_once_the_recorder_has_everything(naive_run):
    """An agent ends only once the readers of its edges have left, and the markers node draws
    until it is stopped: a recorded run's lives in the recorder's process and leaves with it
    (the launcher stops the other viewers once the world and the recorder are done), so no
    recorded run waits out the agents' own 30 s timeout."""
    _, out = naive_run
    assert lingering_readers(out) == []
    assert not (out / "logs" / "markers.log").exists()  # recorded: it rides in the recorder's process
    assert re.search(r"published [1-9]\d* MarkerArrays", (out / "logs" / "recorder.log").read_text())
    done = {log.stem: _done_at(log) for log in (out / "logs").glob("*.log")
            if log.stem == "world" or log.stem.startswith("agent")}
    assert len(done) == 6 and None not in done.values(), done
    assert max(done.values()) - done["world"] < 10.0, done


def _done_at(log) -> float | None:
    """The wall time of a node's "done:" log line (a ROS log stamp, seconds since the epoch)."""
    m = re.search(r"\[(\d+\.\d+)\] \[[^]]+\]: done:", log.read_text())
    return float(m.group(1)) if m else None


def _markers(bag):
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == "/formation/markers"]
        assert conns and conns[0].msgtype == "visualization_msgs/msg/MarkerArray"
        return [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(connections=conns)]


def test_recorded_markers_follow_the_truth_and_the_margins(naive_run):
    from ppc_formation_ros.core.formation import pairwise_distances
    from ppc_formation_ros.core.metrics import funnel_margins
    from ppc_formation_ros.core.simulate import Trajectory

    sc, out = naive_run
    z = np.load(out / "trajectory.npz")
    traj = Trajectory(t=z["t"], q=z["q"], e=z["e"], e_upper=z["e_upper"], e_lower=z["e_lower"],
                      edges=tuple(map(tuple, z["edges"])), q_star=z["q_star"])
    margins = funnel_margins(traj)
    arrays = _markers(out / "bag")
    # rate limit: one MarkerArray per 1/20 s of sim time, at t = 0, 0.05, ... (the last step has no edge views)
    stamps = [a.markers[0].header.stamp.sec * 10**9 + a.markers[0].header.stamp.nanosec for a in arrays]
    assert stamps == [k * 50_000_000 for k in range(int(DURATION * 20))]
    seen_inside = seen_outside = 0
    for arr, ns in zip(arrays, stamps):
        k = int(round(ns / 1e9 * RATE_HZ))
        by_ns = {}
        for mk in arr.markers:
            assert mk.header.frame_id == "world"
            by_ns.setdefault(mk.ns, []).append(mk)
        spheres = sorted(by_ns["agents"], key=lambda mk: mk.id)
        assert [mk.id for mk in spheres] == list(range(1, sc.n + 1))
        assert [mk.text for mk in sorted(by_ns["labels"], key=lambda mk: mk.id)] == [str(i) for i in range(1, sc.n + 1)]
        pos = np.array([[mk.pose.position.x, mk.pose.position.y] for mk in spheres])
        np.testing.assert_allclose(pos, z["q"][k], atol=1e-12)
        edges = sorted(by_ns["edges"], key=lambda mk: mk.id)
        assert len(edges) == len(sc.formation.edges)
        for idx, mk in enumerate(edges):
            mg = margins[k, idx]
            rgba = np.array([mk.color.r, mk.color.g, mk.color.b, mk.color.a])
            if abs(mg) > 1e-9:  # the agent's own view equals the truth to rounding
                np.testing.assert_allclose(rgba, margin_rgba(mg)[0], atol=1e-6)
            if mg > 0:  # inside: red -> yellow -> green with the margin; never the "outside" magenta
                seen_inside += 1
                assert rgba[2] == 0 and rgba[1] == pytest.approx(min(1.0, 2 * mg / MARGIN_FULL), abs=1e-6)
            elif mg < -1e-9:
                seen_outside += 1
                assert tuple(rgba) == (1.0, 0.0, 1.0, 1.0)
            i, j = sc.formation.edges[idx]
            ends = np.array([[p.x, p.y] for p in mk.points])
            np.testing.assert_allclose(ends, z["q"][k][[i - 1, j - 1]], atol=1e-12)
        ghost = next(mk for mk in by_ns["target"] if mk.type == mk.SPHERE_LIST)
        g = np.array([[p.x, p.y] for p in ghost.points])
        # a rigid copy of q*, centred on the formation
        np.testing.assert_allclose(pairwise_distances(g), pairwise_distances(z["q_star"]), atol=1e-9)
        np.testing.assert_allclose(g.mean(axis=0), z["q"][k].mean(axis=0), atol=1e-9)
    assert seen_inside > 50 and seen_outside > 50, (seen_inside, seen_outside)


def _hand_fed_markers(feed, config: str = "pentagon.yaml", **params) -> tuple[list, object]:
    """A markers node (the pentagon's, unless `config`) fed by hand (no executor): `feed(node,
    sc)` calls its handlers. Returns the MarkerArrays it drew and the node (destroyed)."""
    import rclpy
    from rclpy.context import Context

    from ppc_formation_ros.core.scenario import load_scenario
    from ppc_formation_ros.launcher.environment import isolated_process_env
    from ppc_formation_ros.nodes.markers import MarkersNode

    sc = load_scenario(CONFIG / config)
    with isolated_process_env():
        ctx = Context()
        try:
            rclpy.init(context=ctx)
            node = MarkersNode(context=ctx, parameter_overrides=[
                rclpy.parameter.Parameter("scenario", value=str(CONFIG / config)),
                *(rclpy.parameter.Parameter(k, value=v) for k, v in params.items())])
            drawn = []
            node.pub.publish = drawn.append
            feed(node, sc)
            node.destroy_node()
        finally:
            ctx.try_shutdown()
    return drawn, node


def _poses(sc, k):
    from rclpy.serialization import serialize_message

    from ppc_formation_msgs_py import convert, frames

    stamp = convert.ns_to_stamp(k * 1_000_000)
    return serialize_message(convert.poses_to_msg(stamp, frames.WORLD, sc.formation.q_star, [np.eye(2)] * sc.n))


def _view(sc, k, a, ids=None, margin=0.5, frame=None, ns=None):
    from rclpy.serialization import serialize_message

    from ppc_formation_msgs_py import convert, frames

    ids = sc.formation.neighbors(a) if ids is None else ids
    half = np.full(len(ids), 0.5)
    msg = convert.edges_to_msg(convert.ns_to_stamp(k * 1_000_000 if ns is None else ns), frame or frames.agent_frame(a), ids, 0 * half,
                               -half, half, np.full(len(ids), margin))
    return serialize_message(msg)


def _grey(sc, array) -> set:
    """The edges a MarkerArray draws grey (no view)."""
    from ppc_formation_msgs_py import convert

    edges = {m.id: m for m in array.markers if m.ns == "edges"}
    return {e for k, e in enumerate(sc.formation.edges)
            if (edges[k].color.r, edges[k].color.g, edges[k].color.b) == convert.NO_VIEW_RGBA[:3]}


def test_an_agent_that_sends_no_views_greys_its_edges_and_the_markers_go_on():
    """Agent 3 of the pentagon sends no edge views (killed under --on-agent-exit stop). Each
    step is drawn once poses VIEW_WAIT_S newer have come, with agent 3's edges grey and the
    others coloured by their margins, and the node keeps no more than that window."""
    from ppc_formation_msgs_py import convert
    from ppc_formation_ros.nodes.markers import VIEW_WAIT_S

    def feed(node, sc):
        for k in range(400):  # 0.4 s of a 1 kHz run
            node._on_poses(_poses(sc, k))
            for a in (1, 2, 4):
                node._on_edges(a, _view(sc, k, a))
            assert len(node.poses) <= VIEW_WAIT_S * 1000 + 1

    drawn, _ = _hand_fed_markers(feed)
    stamps = [convert.stamp_to_ns(m.markers[0].header.stamp) for m in drawn]
    # 20 Hz of sim time, from step 0, each once poses 0.25 s newer came (the last is at 399 ms)
    assert stamps == [0, 50_000_000, 100_000_000], stamps
    from ppc_formation_ros.core.scenario import load_scenario

    sc = load_scenario(CONFIG / "pentagon.yaml")
    assert _grey(sc, drawn[-1]) == {(i, j) for i, j in sc.formation.edges if i == 3}


def test_bad_poses_and_views_are_dropped_counted_and_the_markers_go_on():
    """Like every node of ours, the markers node never dies of a message (docs/reliability.md):
    in a recorded run it shares the recorder's process, so one rogue message would end the bag.
    Bytes without a stamp, a view of another layout or with a missing edge: each is dropped and
    counted per reason; a bad view's edges are grey, and a step whose poses are bad is not drawn."""
    import struct

    from ppc_formation_msgs_py import convert

    def stamped_junk(k):  # a stamp on the grid, then garbage
        return b"\x00\x01\x00\x00" + struct.pack("<iI", 0, k * 1_000_000) + b"junk"

    def feed(node, sc):
        for k in range(300):
            if k == 50:  # no stamp at all: dropped as it arrives
                node._on_poses(b"\x00\x01\x00\x00garbage")
                node._on_poses(b"\x00\x01")
            elif k == 201:  # truncated: dropped when its step is due, which is then not drawn
                node._on_poses(_poses(sc, k)[:-7])
            else:
                node._on_poses(_poses(sc, k))
            views = {a: _view(sc, k, a) for a in (1, 2, 3, 4)}
            if k == 101:
                views[1] = _view(sc, k, 1, margin=float("nan"))
                views[2] = _view(sc, k, 2, frame="agent_9")
                views[3] = _view(sc, k, 3, ids=[9] + sc.formation.neighbors(3)[1:])
            if k == 151:
                views[4] = stamped_junk(k)
            for a, data in views.items():
                node._on_edges(a, data)
            node._on_edges(1, _view(sc, k, 1)[:3])  # too short for a stamp
        node._on_edges(2, _view(sc, 0, 2, ns=299_000_001))  # off the 1 kHz grid

    drawn, node = _hand_fed_markers(feed)
    from ppc_formation_ros.core.scenario import load_scenario

    sc = load_scenario(CONFIG / "pentagon.yaml")
    stamps = [convert.stamp_to_ns(m.markers[0].header.stamp) // 1_000_000 for m in drawn]
    # 20 Hz of sim time from each drawn step: 50 and 201 had bad poses, so 51 and 202 were next
    assert stamps == [0, 51, 101, 151, 202, 252], stamps
    assert dict(node.dropped_by_topic) == {
        ("/world/poses", "malformed"): 3, ("/agent_1/edges", "malformed"): 300,
        ("/agent_1/edges", "non_finite"): 1, ("/agent_2/edges", "frame_id"): 1,
        ("/agent_3/edges", "neighbor_ids"): 1, ("/agent_4/edges", "malformed"): 1,
        ("/agent_2/edges", "stamp_grid"): 1}
    assert node.stats()["dropped_messages"]["malformed"] == 304
    assert _grey(sc, drawn[2]) == {(i, j) for i, j in sc.formation.edges if i in (1, 2, 3)}
    assert _grey(sc, drawn[3]) == {(i, j) for i, j in sc.formation.edges if i == 4}
    assert _grey(sc, drawn[4]) == set()


def test_poses_that_decode_but_cannot_be_drawn_are_dropped():
    """A zero orientation quaternion (scipy refuses to make a rotation of it) and finite but
    absurd positions (the aligned ghost overflows): well-formed poses that cannot be drawn. Each
    such step is dropped, and the next one is drawn."""
    from geometry_msgs.msg import Quaternion
    from rclpy.serialization import serialize_message

    from ppc_formation_msgs_py import convert, frames

    def poses(sc, k, q=None, zero_orientation=False):
        msg = convert.poses_to_msg(convert.ns_to_stamp(k * 1_000_000), frames.WORLD,
                                   sc.formation.q_star if q is None else q, [np.eye(2)] * sc.n)
        if zero_orientation:
            msg.poses[0].orientation = Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)
        return serialize_message(msg)

    def feed(node, sc):
        for k in range(60):
            if k == 0:
                data = poses(sc, k, zero_orientation=True)
            elif k == 51:
                huge = np.full((sc.n, 2), 1.5e308)
                huge[::2] *= 0.9
                data = poses(sc, k, q=huge)  # finite, but their sum is not: the alignment's SVD fails
            else:
                data = poses(sc, k)
            node._on_poses(data)
            for a in (1, 2, 3, 4):
                node._on_edges(a, _view(sc, k, a))

    drawn, node = _hand_fed_markers(feed)
    stamps = [convert.stamp_to_ns(m.markers[0].header.stamp) // 1_000_000 for m in drawn]
    assert stamps == [1, 52], stamps
    assert dict(node.dropped_by_topic) == {("/world/poses", "malformed"): 1, ("/world/poses", "non_finite"): 1}


def test_the_stamps_are_checked_on_the_runs_rate_not_the_files():
    """A 100 Hz scenario file run at --rate 1000: the launcher gives the markers the run's rate
    (control_rate_hz); on the file's grid, 9 of 10 poses and views were dropped as stamp_grid."""
    from ppc_formation_msgs_py import convert

    def feed(node, sc):
        for k in range(300):  # 0.3 s at 1 kHz
            node._on_poses(_poses(sc, k))
            for a in (1, 2, 3, 4):
                node._on_edges(a, _view(sc, k, a))

    drawn, node = _hand_fed_markers(feed, "pentagon_realtime.yaml", control_rate_hz=1000.0)
    assert not node.dropped_by_topic, dict(node.dropped_by_topic)
    assert [convert.stamp_to_ns(m.markers[0].header.stamp) // 1_000_000 for m in drawn] == [0, 50, 100, 150, 200, 250]
