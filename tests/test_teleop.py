"""Teleop of the centroid in a real-time run: the leader takes /formation/cmd_vel as v_d, drops
and reports invalid Twists, and falls back to the scenario's v_d when the commands go stale. The
run is recorded: its bag holds every step and the commands."""
import os
import threading
import time

import numpy as np
import pytest
import yaml

from conftest import CONFIG
from ros_helpers import bag_metadata, lingering_readers, spin_for

pytestmark = pytest.mark.ros

A, B = (0.4, 0.0), (0.0, 0.3)  # B is far from the fallback v_d(t) = 0.3 [sin 0.5t, cos 0.5t] of t = 5..10 s
INVALID = ((float("nan"), 0.0, 0.0), (float("inf"), 0.0, 0.0), (50.0, 0.0, 0.0), (0.1, 0.0, 0.2))


def _scenario(tmp_path):
    """The §6.3 maneuver at 100 Hz for 10 s, slower, with a funnel wide enough for a 100 Hz loop."""
    data = yaml.safe_load((CONFIG / "maneuver.yaml").read_text())
    data["name"] = "maneuver_teleop"
    data["performance"]["rho_inf"] = 0.3
    for comp in data["leader"]["velocity"]:  # v_d = 0.3 [sin 0.5t, cos 0.5t]
        comp["amplitude"] = 0.3
    data["simulation"] = {"duration": 10.0, "rate_hz": 100, "method": "sampled"}
    path = tmp_path / "maneuver_teleop.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _drive(domain, stamps, diags, done):
    """Publish A, then B (with invalid Twists among the A's), then nothing; note the sim time
    (the latest /world/poses stamp) at each phase change."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray, Twist
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from ppc_formation_msgs_py import qos, topics
    from ppc_formation_ros.launcher.environment import isolated_env

    old = dict(os.environ)
    os.environ.update(isolated_env(domain))
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("teleop_test", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        now = {"t": None, "c": None, "moving": 0}

        def on_poses(m):
            t = m.header.stamp.sec + m.header.stamp.nanosec / 1e9
            c = np.mean([[p.position.x, p.position.y] for p in m.poses], axis=0)
            if now["t"] is not None and t > now["t"]:
                speed = np.linalg.norm(c - now["c"]) / (t - now["t"])
                now["moving"] = now["moving"] + 1 if speed > 0.2 else 0
            now.update(t=t, c=c)

        node.create_subscription(PoseArray, topics.WORLD_POSES, on_poses, qos.STATE)
        node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                 lambda m: diags.extend(s for s in m.status if s.name == "leader/teleop"), qos.DIAGNOSTICS)
        pub = node.create_publisher(Twist, topics.FORMATION_CMD_VEL, 10)

        def send(v):
            msg = Twist()
            msg.linear.x, msg.linear.y = float(v[0]), float(v[1])
            msg.linear.z = float(v[2]) if len(v) > 2 else 0.0
            pub.publish(msg)

        deadline = time.monotonic() + 90
        # the leader listens, and the run is past its start-up transient: in real time the world
        # steps at once, while the agents' first commands are still on their way (up to 2 s on a
        # loaded machine); then the centroid moves at the scenario's v_d, 0.3 m/s
        while (now["moving"] < 20 or pub.get_subscription_count() < 1) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        for _ in range(10):  # 0.5 s of A before the measured window: discovery settles
            send(A)
            spin_for(ex, 0.05)
        for phase, (v, seconds) in enumerate(((A, 2.0), (B, 2.0))):
            stamps.append(now["t"])
            end = time.monotonic() + seconds
            sent = 0
            while time.monotonic() < end:
                send(v)
                if phase == 0 and sent == 10:
                    for bad in INVALID:
                        send(bad)
                        spin_for(ex, 0.01)
                sent += 1
                spin_for(ex, 0.05)
        stamps.append(now["t"])
        while not done.is_set():
            ex.spin_once(timeout_sec=0.05)
        node.destroy_node()
    finally:
        ctx.try_shutdown()
        os.environ.clear()
        os.environ.update(old)


def _feedforward_v_d(bag, sc):
    """(t_k, v_d(t_k)) the leader sent, from the recorded /agent_<L>/feedforward = R_L^T n v_d
    (identity frames here, so v_d = feedforward / n)."""
    from geometry_msgs.msg import TwistStamped
    from rclpy.serialization import deserialize_message

    from ppc_formation_msgs_py import convert, topics
    from ppc_formation_ros.bag import reader

    out = []
    for _, _, data, _, _ in reader.messages(bag, [topics.feedforward(sc.leader)]):
        msg = deserialize_message(data, TwistStamped)
        out.append((convert.stamp_to_time(msg.header.stamp), *(convert.twist_to_vector(msg, sc.m) / sc.n)))
    arr = np.array(sorted(out))
    return arr[:, 0], arr[:, 1:]


# real time on a shared 2-core machine: one retry for a scheduling stall (pytest-rerunfailures)
@pytest.mark.flaky(reruns=1)
def test_the_centroid_follows_teleop_twists_and_invalid_ones_are_dropped(tmp_path):
    from ppc_formation_ros.core.scenario import load_scenario
    from ppc_formation_ros.launcher import run_formation

    sc = load_scenario(_scenario(tmp_path)).with_overrides(method="sampled")
    said, stamps, diags = [], [], []
    domain = threading.Event()
    done = threading.Event()
    holder = {}

    def report(msg):
        said.append(msg)
        if "on ROS_DOMAIN_ID" in msg:
            holder["domain"] = int(msg.split("on ROS_DOMAIN_ID", 1)[1].split()[0])
            domain.set()

    runner = threading.Thread(target=lambda: holder.setdefault(
        "res", run_formation(sc, "realtime", tmp_path / "run", plots=False, report=report, record=True,
                             # this checks that v_d follows the Twists: a loaded test machine's late
                             # commands must not be zeroed as stale meanwhile (tests/test_faults.py does that)
                             stale_periods=50)))
    runner.start()
    assert domain.wait(60), said
    driver = threading.Thread(target=_drive, args=(holder["domain"], stamps, diags, done))
    driver.start()
    runner.join(timeout=120)
    done.set()
    driver.join(timeout=30)
    res = holder["res"]
    assert res.exit_code == 0, res.messages
    assert len(stamps) == 3 and None not in stamps, stamps

    z = np.load(tmp_path / "run" / "trajectory.npz")
    t = z["t"][:-1]
    v = np.diff(z["q"].mean(axis=1), axis=0) / np.diff(z["t"])[:, None]

    ff_t, ff_v = _feedforward_v_d(tmp_path / "run" / "bag", sc)

    a0, b0, b1 = stamps
    # each change of v_d takes up to 0.5 s at teleop_max_accel = 1 m/s^2
    for (lo, hi), want in (((a0 + 0.3, b0), A), ((b0 + 0.7, b1), B)):
        sel = (t >= lo) & (t < hi)
        assert sel.sum() > 50, (lo, hi)
        np.testing.assert_allclose(v[sel].mean(axis=0), want, atol=0.03)  # the centroid follows
        # the leader's v_d is the command at every step: no dropped Twist was ever applied
        fsel = (ff_t >= lo) & (ff_t < hi)
        assert fsel.sum() > 50
        np.testing.assert_allclose(ff_v[fsel], np.broadcast_to(want, ff_v[fsel].shape), atol=1e-12)
    # stale: back to the scenario's v_d(t) = 0.3 [sin 0.5t, cos 0.5t]
    sel = t >= b1 + 1.3
    assert sel.sum() > 50
    v_d = 0.3 * np.column_stack([np.sin(0.5 * t[sel]), np.cos(0.5 * t[sel])])
    assert np.linalg.norm(v[sel] - v_d, axis=1).mean() < 0.06  # real time on 2 cores: a step's latency
    assert np.linalg.norm(v[sel] - np.array(B), axis=1).min() > 0.3  # not the last command held
    assert np.linalg.norm(v[sel], axis=1).min() > 0.15  # nor zero
    # every invalid Twist was reported on /diagnostics, with its reason
    reasons = [s.message for s in diags]
    assert len(diags) == len(INVALID), reasons
    assert sum("non-finite" in r for r in reasons) == 2
    assert sum("exceeds the limit" in r for r in reasons) == 1 and sum("linear.z" in r for r in reasons) == 1
    assert all(s.level == b"\x01" or s.level == 1 for s in diags)
    # the bag of a real-time run holds every step, the last one too, and the teleop commands
    _, counts = bag_metadata(tmp_path / "run" / "bag")
    assert counts["/world/poses"] == sc.steps + 1 and counts["/formation/cmd_vel"] > 80, counts
    assert lingering_readers(tmp_path / "run") == []  # no agent waited for the recorder (it waited 30 s)
    log = (tmp_path / "run" / "logs" / "leader.log").read_text()
    assert "commands active" in log and "commands stale" in log
