"""The one main() every node uses (the demo_nodes_py talker pattern, on the EventsExecutor).

rclpy's MultiThreadedExecutor stalls on Jazzy (ros2/rclpy#1452); the EventsExecutor was 4-5x
faster than the SingleThreadedExecutor for lockstep (shared/notes/ros2_performance.md).
SIGINT and SIGTERM are ours, not rclpy's: they end the spin loop between callbacks, and every
node then closes normally (the recorder its bag, the world its partial output). What had
already arrived is still handled for STOP_GRACE_S first; a node that ends then decides the
exit code as it would have without the signal, so a failure in the grace is reported, not 0.

rclpy's teardown (removing the nodes from the executor, destroying them, shutting the context
down) is bounded, phase by phase, because rclpy 7.1.6 can block in it forever. It was seen
once in six full test suites: the world hung in Node.destroy_node at destroy_when_not_in_use,
after it had written its output, until the launcher killed it 154 s later.
- A blocked C call holds the GIL, so no Python thread could act. The guard is outside Python:
  faulthandler's own thread dumps every stack to the log, and SIGALRM, whose default action ends
  the process, then ends it.
- The launcher takes -SIGALRM as "its work ended well, its teardown was cut short"
  (launcher/processes.TEARDOWN_CUT_SHORT). A process that was failing anyway exits 1 instead
  (faulthandler's exit).
- The nodes' own closing (the recorder's bag, the world's output, the stats files) runs
  between the two guarded phases, unbounded. One node's failing close does not skip the
  others' (in one process, the world's output and the recorder's bag): the first error is
  raised once every node has closed and rclpy is down, so the process exits 1 with it.
"""
from __future__ import annotations

import ctypes
import faulthandler
import os
import signal
import sys
import time
from contextlib import contextmanager

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from ..runtime import scheduling

STOP_POLL_S = 0.1  # how soon a SIGINT or SIGTERM is acted on
# after a SIGINT or SIGTERM, the callbacks of what already arrived still run for this long before
# the nodes close: the launcher stops the processes of a run at once (but the recorder), and what
# an agent had just received would go unanswered
STOP_GRACE_S = 0.1
# then, before the nodes' writers go, their readers get this long in all to acknowledge what was
# sent: a recorder stopped after the others (launcher/run.py) then holds every message they sent
STOP_ACK_S = 1.0
# Each of the two rclpy teardown phases may take TEARDOWN_LIMIT_S plus TEARDOWN_PER_ENTITY_S per
# entity of the process's nodes (then the stacks, and the end): at n = 100 with a Discovery
# Server, the world's ~215 took more than 10 s to destroy, and cutting that short left its
# readers for the agents to wait out (30 s). A pentagon's process destroys its nodes in under
# 0.1 s; with 10 s here, one hung agent ended a 3 s run 13.6 s late (docs/reliability.md).
TEARDOWN_LIMIT_S = 3.0
TEARDOWN_PER_ENTITY_S = 0.2


class NodeFailed(RuntimeError):
    """A node cannot go on; main() logs it and exits with `code`."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message)
        self.code = code


def run_node(factory, args=None) -> int:
    """Build the node, spin it until its `done` Future completes (with the exit code) or the
    process is interrupted, then clean up. Returns the process exit code."""
    return run_nodes([factory], args)


def run_nodes(factories, args=None, companions=()) -> int:
    """Several nodes in one process and one executor (agents grouped per process): spin until
    every node's `done` completes with 0, or any with an error, or the process is interrupted.
    Returns 0, or the code of the first node that failed. `companions` are factories of nodes
    that share the process but not the decision to end it (the markers node beside the
    recorder, the agents beside the world in nodes/container.py): they run until the others are
    done, and close with them; one that fails ends the process with its code."""
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1` dumps every stack to stderr
    stop = _stop_on_signals()
    # the control loop's real-time priority, if the launcher gave one: now, so that every thread
    # of ROS and Fast DDS inherits it (runtime/scheduling.py)
    if (line := scheduling.apply_from_env()) is not None:
        print(f"[scheduling] {line}", file=sys.stderr, flush=True)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    executor = None
    code = 0
    ended_well = False  # done with 0, or stopped by a signal: what a cut-short teardown then reports
    try:
        for factory in factories:
            nodes.append(factory())
        deciding = list(nodes)
        for factory in companions:
            nodes.append(factory())
        executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        done = _all_or_failure([n.done for n in deciding], [n.done for n in nodes[len(deciding):]])
        if not _spin_until(executor, done, stop):
            ended_well = True  # stopped by a signal (the finally below closes every node)
            return code
        code = done.result()
        for node in nodes:
            failure = getattr(node, "failure", None)
            if failure is not None:
                raise failure
        ended_well = code == 0
    except (KeyboardInterrupt, ExternalShutdownException):
        ended_well = True
    except RCLError:
        if rclpy.ok():
            raise
        # SIGINT shut the context down while a callback was publishing: an interruption, not a
        # fault (seen on a loaded machine: "publisher's context is invalid")
        ended_well = True
    except NodeFailed as err:
        name = next((node.get_fully_qualified_name() for node in nodes if getattr(node, "failure", None) is err),
                    None) or _failed_node_name(err)
        print(f"[{name}] error: {err}", file=sys.stderr, flush=True)
        code = err.code
    finally:
        _close(nodes, executor, stop, ended_well)
    return code


def _stop_on_signals() -> Future:
    """A Future that SIGINT and SIGTERM complete. They only ask the spin loop to stop: rclpy's
    own handlers shut the context down under a running callback and raise KeyboardInterrupt at
    any bytecode (a bag with a torn chunk was seen); here every callback finishes first."""
    stop = Future()

    def request_stop(signum, _frame):
        if not stop.done():
            stop.set_result(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, request_stop)
    return stop


def _spin_until(executor, done: Future, stop: Future) -> bool:
    """Spin until `done`; True if it completed, False if a signal stopped the process first.
    rclpy 7.1.6's EventsExecutor.spin_until_future_complete(f) with no timeout never returns and
    never runs a callback; with a timeout it works, but only once it is idle (an always-busy
    executor never reached its timeout), so it waits on `done` or `stop`. After a stop, a node
    that ends within STOP_GRACE_S still counts."""
    until = _first_of(done, stop)
    while not done.done() and not stop.done():
        executor.spin_until_future_complete(until, timeout_sec=STOP_POLL_S)
    if done.done():
        return True
    end = time.monotonic() + STOP_GRACE_S
    while not done.done() and (left := end - time.monotonic()) > 0:
        executor.spin_once(timeout_sec=min(left, 0.01))  # one callback, or a wait of 10 ms
    return done.done()


def _close(nodes, executor, stop: Future, ended_well: bool) -> None:
    """Stop the executor, then close and destroy every node: destroying entities the
    EventsExecutor still holds can block forever in rclpy 7.1.6 (a hang in
    EventHandler.__exit__ during destroy_node after SIGINT was seen)."""
    limit = TEARDOWN_LIMIT_S + TEARDOWN_PER_ENTITY_S * sum(map(_entities, nodes))
    if executor is not None:
        with bounded_teardown(ended_well, limit):
            for node in nodes:
                executor.remove_node(node)
            executor.shutdown(timeout_sec=2.0)
    if stop.done():
        _wait_for_acks(nodes, STOP_ACK_S)
    failed_close = None
    for node in nodes:
        closing = getattr(node, "on_shutdown", None)  # e.g. the recorder closes its bag
        if closing is None:
            continue
        try:
            closing()
        except Exception as err:  # raised below, once the others have closed
            failed_close = failed_close or err
            ended_well = False
    with bounded_teardown(ended_well, limit):
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    if failed_close is not None:
        raise failed_close


def exit_process(code: int):
    """End a node process with `code` once run_nodes has returned: its files are closed, its
    nodes destroyed and rclpy shut down. The other participants were told that it left when
    its last node was destroyed (strace: the participant's goodbyes go out in destroy_node,
    none in rclpy.try_shutdown). The interpreter's
    own finalization after that took 0.15 s of a core in every node process (0.01 s skipped),
    7 processes at the end of a pentagon run and 101 at n = 100, on 2 cores. Every stream is
    flushed first: os._exit flushes none."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed or gone: nothing more can reach it
            pass
    ctypes.CDLL(None).fflush(None)  # C's streams too (rcutils' log lines)
    os._exit(code)


def _failed_node_name(err: NodeFailed) -> str:
    """The node a NodeFailed raised while it was being built came from: the innermost frame
    of its traceback that runs a method of a node whose rclpy part exists (its name is known).
    Grouped agents are built one after another, and the one that failed is not in `nodes`."""
    from rclpy.node import Node

    name, tb = "node", err.__traceback__
    while tb is not None:
        owner = tb.tb_frame.f_locals.get("self")
        if isinstance(owner, Node):
            try:
                name = owner.get_fully_qualified_name()
            except Exception:  # it failed before its rclpy node existed
                pass
        tb = tb.tb_next
    return name


def _wait_for_acks(nodes, limit_s: float) -> None:
    """Wait, `limit_s` in all, until every reader of the nodes' reliable writers has acknowledged
    all they sent. A writer destroyed first takes the samples still being repaired with it: a
    Ctrl-C'd recorded run lacked the last 24 measurements of one agent whose commands answering
    them it had."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + limit_s
    for node in nodes:
        for pub in node.publishers:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            try:
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except RCLError:  # a writer rmw could not ask (its context going away): nothing to wait for
                pass


def _entities(node) -> int:
    """The publishers, subscriptions, services, clients and timers a node's teardown destroys."""
    return sum(len(list(group)) for group in (node.publishers, node.subscriptions, node.services, node.clients,
                                               node.timers))


@contextmanager
def bounded_teardown(ended_well: bool, limit_s: float):
    """Bound a phase of rclpy's teardown (module docstring): past `limit_s`, every thread's
    stack goes to stderr, then the process ends: by SIGALRM if `ended_well`, else with exit
    code 1. Neither needs the GIL, which a call blocked in rclpy holds."""
    sys.stderr.flush()
    faulthandler.dump_traceback_later(limit_s, exit=not ended_well)
    if ended_well:
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.setitimer(signal.ITIMER_REAL, limit_s + 0.5)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        faulthandler.cancel_dump_traceback_later()


def take_queued(subscription) -> list:
    """The messages already queued on `subscription`, oldest first, taken at once without
    waiting: what a real-time agent finds behind the message it is handling. It is the call
    every rclpy executor takes a message with (`handle.take_message`, one per event); the
    EventsExecutor's own takes for the events of those messages then find nothing, and it skips
    them."""
    out = []
    with subscription.handle:
        while (info := subscription.handle.take_message(subscription.msg_type, subscription.raw)) is not None:
            out.append(info[0])
    return out


def _first_of(*futures) -> Future:
    """A Future done (with None) as soon as any of `futures` is."""
    out = Future()
    for f in futures:
        f.add_done_callback(lambda _f: out.done() or out.set_result(None))
    return out


def _all_or_failure(futures, watched=()) -> Future:
    """A Future done with 0 once every one of `futures` is done with 0, or with the first
    non-zero result of those or of `watched` (whose 0 does not count)."""
    out = Future()

    def check(g):
        if out.done():
            return
        if g.result() != 0:
            out.set_result(g.result())
        elif all(f.done() for f in futures):
            out.set_result(0)

    for f in (*futures, *watched):
        f.add_done_callback(check)
    return out
