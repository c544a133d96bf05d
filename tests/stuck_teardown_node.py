"""A node whose rclpy teardown blocks, as rclpy 7.1.6's can (docs/reliability.md "A node's
teardown hangs"): it ends at once (done with 0, or failing with code 2: argv[1] is ok, fail or
clean), then its destroy_node blocks in libc's sleep() called through ctypes.PyDLL, which keeps
the GIL, as a call blocked inside rclpy does, so that no Python thread of the process can run;
again after a signal, which ends a sleep() (the launcher's SIGINT at the run's end does, when
the run ends before the guard).
`clean` does not block. nodes/spin's guard is shortened to 1 s."""
import ctypes
import sys
import time

from rclpy.node import Node
from rclpy.task import Future

from ppc_formation_ros.nodes import spin

spin.TEARDOWN_LIMIT_S, spin.TEARDOWN_PER_ENTITY_S = 1.0, 0.0
how = sys.argv[1]  # ok | fail | clean


class Stuck(Node):
    def __init__(self):
        super().__init__("stuck_teardown")
        self.done, self.failure = Future(), None
        self.create_timer(0.05, self.end)

    def end(self):
        if how == "fail":
            self.failure = spin.NodeFailed("failed on purpose", 2)
        self.done.set_result(2 if how == "fail" else 0)

    def destroy_node(self):
        print("destroying the node", file=sys.stderr, flush=True)
        if how != "clean":
            while True:  # as a blocked call in rclpy would, it outlasts a signal (sleep() returns on one)
                ctypes.PyDLL(None).sleep(60)
        super().destroy_node()


code = spin.run_node(Stuck)
time.sleep(2.0)  # past the guard's limit: a guard left armed would end the process here
print(f"run_node returned {code}", file=sys.stderr, flush=True)
sys.exit(code)
