"""nodes/spin, the main loop every node of ours runs, on real rclpy:
- take_queued under the EventsExecutor: a callback that takes what is queued behind its message
  gets each message once, in order, and the executor's own takes for the drained messages find
  nothing, which it skips (a real-time agent relies on this to answer only the newest
  measurement: docs/conventions.md);
- the bounded teardown: a node process whose rclpy teardown blocks in C, holding the GIL as
  rclpy 7.1.6's hang did, still ends, with its stacks in its log and an exit status that tells
  the launcher whether its work had ended well (docs/reliability.md)."""
import os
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


def _run_node_script(tmp_path, *args, timeout: float) -> subprocess.CompletedProcess:
    """A node script in a domain of its own, on UDP on loopback as a run's processes are (one
    that ends by SIGALRM leaves no shared memory)."""
    from ppc_formation_ros.launcher.discovery import loopback_env
    from ppc_formation_ros.launcher.environment import isolated_env, unique_domain

    with unique_domain() as domain:
        env = loopback_env(isolated_env(domain), tmp_path / "profiles.xml", agents=0)
        return subprocess.run([sys.executable, *map(str, args)], env=env, capture_output=True, text=True,
                              timeout=timeout)


@pytest.mark.parametrize("how, status", [("ok", -signal.SIGALRM), ("fail", 1), ("clean", 0)])
def test_a_teardown_blocked_in_rclpy_is_cut_short_with_the_stacks_in_the_log(tmp_path, how, status):
    from ppc_formation_ros.launcher.processes import TEARDOWN_CUT_SHORT

    t0 = time.monotonic()
    popen = _run_node_script(tmp_path, STUCK_NODE, how, timeout=45)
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


# nodes in one process (two, as grouped agents or the container): `argv[1]` says what goes wrong
TWO_NODES = """
import os
import signal
import sys
from pathlib import Path
from rclpy.node import Node
from rclpy.task import Future
from ppc_formation_ros.nodes import spin

how, marker = sys.argv[1], Path(sys.argv[2])


class Ends(Node):
    def __init__(self, name, fail_close=False):
        super().__init__(name, namespace="/probe")
        self.done, self.failure, self.fail_close = Future(), None, fail_close
        self.create_timer(0.05, lambda: self.done.done() or self.done.set_result(0))

    def on_shutdown(self):
        if self.fail_close:
            raise OSError(28, "No space left on device")
        marker.write_text("closed")


class BadParameters(Node):
    def __init__(self):
        super().__init__("agent", namespace="/agent_3")
        raise spin.NodeFailed("invalid parameters: k must be > 0", code=2)


class FailsInTheGrace(Node):
    # sends itself SIGINT, then fails in a callback of the grace that follows (spin's handler
    # is wrapped, so the failure comes only after the signal)

    def __init__(self):
        super().__init__("grace", namespace="/probe")
        self.done, self.failure, self.signalled = Future(), None, False
        ours = signal.getsignal(signal.SIGINT)

        def wrapped(signum, frame):
            ours(signum, frame)
            self.signalled = True

        signal.signal(signal.SIGINT, wrapped)
        self.create_timer(0.2, lambda: os.kill(os.getpid(), signal.SIGINT))
        self.create_timer(0.005, self.check)

    def check(self):
        if self.signalled and self.failure is None:
            self.failure = spin.NodeFailed("failed in the grace", code=4)
            self.done.set_result(4)


if how == "close":  # the first node's close fails; the second still closes its files
    factories = [lambda: Ends("first", fail_close=True), lambda: Ends("second")]
elif how == "grace":  # a node fails after SIGINT, while what already arrived is handled
    spin.STOP_GRACE_S = 5.0  # room for its 5 ms timer on a loaded machine (the grace ends when it fails)
    factories = [FailsInTheGrace]
else:  # the second node fails while it is built
    factories = [lambda: Ends("first"), BadParameters]
sys.exit(spin.run_nodes(factories))
"""


def _run_two_nodes(tmp_path, how):
    script = tmp_path / "two_nodes.py"
    script.write_text(TWO_NODES)
    return _run_node_script(tmp_path, script, how, tmp_path / "closed", timeout=60)


def test_one_nodes_failing_close_does_not_skip_the_others_and_the_process_fails(tmp_path):
    """In one process (the container: the world's output, then the recorder's bag), the world's
    close failing on a full disk does not skip the recorder's, so the bag keeps its end."""
    done = _run_two_nodes(tmp_path, "close")
    assert (tmp_path / "closed").read_text() == "closed", done.stderr  # the second node closed
    assert done.returncode == 1 and "No space left on device" in done.stderr, done.stderr


def test_a_node_that_fails_while_built_is_named_itself_not_the_one_before(tmp_path):
    done = _run_two_nodes(tmp_path, "build")
    assert done.returncode == 2, done.stderr
    assert "[/agent_3/agent] error: invalid parameters: k must be > 0" in done.stderr, done.stderr
    assert "[/probe/first] error" not in done.stderr


def test_a_node_that_fails_in_the_grace_after_sigint_fails_the_process(tmp_path):
    """After SIGINT, what already arrived is still handled for spin.STOP_GRACE_S; a node that
    fails then fails the process, with its error reported."""
    done = _run_two_nodes(tmp_path, "grace")
    assert done.returncode == 4, done.stderr
    assert "[/probe/grace] error: failed in the grace" in done.stderr, done.stderr


def test_a_node_process_ends_with_its_code_and_every_stream_flushed():
    """nodes/spin.exit_process ends a node process with os._exit, which flushes nothing: what
    Python and C (rcutils' log lines) still buffer must reach the log all the same."""
    script = ("import ctypes, sys\n"
              "from ppc_formation_ros.nodes.spin import exit_process\n"
              "sys.stdout.write('python out;')\n"
              "sys.stderr.write('python err;')\n"
              "libc = ctypes.CDLL(None)\n"
              "libc.printf(b'c out;')\n"
              "exit_process(3)\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # buffered, as a file is
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 3, done.stderr
    assert done.stdout == "python out;c out;" and done.stderr == "python err;", (done.stdout, done.stderr)
