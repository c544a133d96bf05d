"""nodes/spin.take_queued under the EventsExecutor that every node of ours spins on: a callback
that takes what is queued behind its message gets each message once, in order, and the
executor's own takes for the drained messages find nothing, which it skips (a real-time agent
relies on this to answer only the newest measurement: docs/conventions.md)."""
import time

import pytest

from ros_helpers import spin_for

pytestmark = pytest.mark.ros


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
