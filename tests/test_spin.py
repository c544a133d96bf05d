"""nodes/spin, the main loop every node of ours runs, on real rclpy:
- take_queued under the EventsExecutor: a callback that takes what is queued behind its message
  gets each message once, in order, and the executor's own takes for the drained messages find
  nothing, which it skips (a real-time agent relies on this to answer only the newest
  measurement: docs/conventions.md);
- the bounded teardown: a node process whose rclpy teardown blocks in C, holding the GIL as
  rclpy 7.1.6's hang did, still ends, with its stacks in its log and an exit status that tells
  the launcher whether its work had ended well (docs/reliability.md)."""
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT
from ros_helpers import spin_for

pytestmark = pytest.mark.ros

STUCK_NODE = ROOT / "tests" / "stuck_teardown_node.py"


def test_take_queued_drains_the_backlog_and_the_executor_never_repeats_a_message():
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    from ppc_formation_ros.launcher.environment import isolated_process_env
    from ppc_formation_ros.nodes.spin import take_queued

    with isolated_process_env():
        ctx = Context()
        try:
            rclpy.init(context=ctx)
            node = rclpy.create_node("drain_probe", context=ctx)
            calls = []

            def on_message(data):
                calls.append([deserialize_message(m, String).data for m in [data, *take_queued(sub)]])

            sub = node.create_subscription(String, "backlog", on_message, 100, raw=True)
            pub = node.create_publisher(String, "backlog", 100)
            ex = EventsExecutor(context=ctx)
            ex.add_node(node)

            deadline = time.monotonic() + 20
            while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
                spin_for(ex, 0.05)
            assert pub.get_subscription_count() == 1
            for k in range(5):  # all queued before the executor runs a callback
                pub.publish(String(data=str(k)))
            time.sleep(1.0)  # Fast DDS's own threads receive them meanwhile
            spin_for(ex, 0.5)
            assert calls == [["0", "1", "2", "3", "4"]]  # one callback; the four behind it drained
            pub.publish(String(data="5"))
            spin_for(ex, 0.5)
            assert calls == [["0", "1", "2", "3", "4"], ["5"]]  # and nothing was delivered twice
            ex.shutdown(timeout_sec=2.0)
            node.destroy_node()
        finally:
            ctx.try_shutdown()


@pytest.mark.parametrize("how, status", [("ok", -signal.SIGALRM), ("fail", 1), ("clean", 0)])
def test_a_teardown_blocked_in_rclpy_is_cut_short_with_the_stacks_in_the_log(tmp_path, how, status):
    from ppc_formation_ros.launcher.discovery import loopback_env
    from ppc_formation_ros.launcher.environment import isolated_env, unique_domain
    from ppc_formation_ros.launcher.processes import TEARDOWN_CUT_SHORT

    with unique_domain() as domain:
        # UDP on loopback, as a run's processes: one that ends by SIGALRM leaves no shared memory
        env = loopback_env(isolated_env(domain), tmp_path / "profiles.xml")
        t0 = time.monotonic()
        popen = subprocess.run([sys.executable, str(STUCK_NODE), how], env=env,
                               capture_output=True, text=True, timeout=45)
        took = time.monotonic() - t0
    log = popen.stderr
    assert "destroying the node" in log, log
    assert popen.returncode == status, log
    if how == "clean":
        assert "run_node returned 0" in log and "Timeout" not in log, log  # the guards were disarmed
        return
    assert took < 20, took  # not the 60 s the teardown would have blocked
    assert "Timeout (0:00:01)!" in log and "destroy_node" in log, log  # faulthandler's dump of the stacks
    assert "run_node returned" not in log
    assert (popen.returncode == TEARDOWN_CUT_SHORT) == (how == "ok")  # what the launcher takes as done
