"""Real-time scheduling of the control loop's processes: SCHED_FIFO, as real-time ROS 2 control
loops run (ros2_control's controller manager asks for SCHED_FIFO 50 and goes on without it
when the system refuses). docs/conventions.md "Scheduling" has the rules.

The launcher decides the priority and gives it to the world, the agents and the leader (or the
one-process container), and to the recorder, which must keep up with them, in the environment,
`PPC_RT_PRIORITY`. Each of those processes applies it in `nodes/spin.py` just before
`rclpy.init`: its imports ran at normal priority (a hundred processes importing at SCHED_FIFO
would starve discovery), and every thread ROS and Fast DDS create afterwards inherits the
policy (a new thread takes its creator's scheduling).
Nothing here imports rclpy.
"""
from __future__ import annotations

import os
import threading

ENV = "PPC_RT_PRIORITY"
DEFAULT_PRIORITY = 50  # ros2_control's default thread_priority; real time mode's default
MAX_PRIORITY = 99


def check_priority(priority: int) -> None:
    """ValueError unless 0 (normal scheduling) or a SCHED_FIFO priority."""
    if not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"--rt-priority must be 0 (normal scheduling) or a SCHED_FIFO priority 1..{MAX_PRIORITY}, "
                         f"got {priority}")


def _set_fifo(priority: int) -> str | None:
    """Put the calling thread under SCHED_FIFO at `priority`; None, or why the system refused."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as err:  # AttributeError: no SCHED_FIFO on this platform
        return f"{type(err).__name__}: {err}"
    return None


def refusal(priority: int) -> str | None:
    """Why this machine refuses SCHED_FIFO at `priority` to this user, or None if it allows it.
    Asked for real, on a thread of its own that ends at once (a thread's policy is its own), so
    a container without CAP_SYS_NICE is found out as surely as a user without `ulimit -r`."""
    box = {}
    t = threading.Thread(target=lambda: box.setdefault("why", _set_fifo(priority)), name="rt-probe")
    t.start()
    t.join()
    why = box.get("why")
    return None if why is None else (f"SCHED_FIFO {priority} refused ({why}): it needs CAP_SYS_NICE (root "
                                     f"has it, unless a container took it away) or `ulimit -r` of at least {priority}")


def apply_from_env(environ=None) -> str | None:
    """Put the calling thread (a node process's main thread, before rclpy.init) under
    SCHED_FIFO at the priority `PPC_RT_PRIORITY` names. Returns a line for the process's log:
    what it now runs at, or why it still runs at normal priority; None when none was asked."""
    value = (os.environ if environ is None else environ).get(ENV, "")
    if not value:
        return None
    try:
        priority = int(value)
        check_priority(priority)
    except ValueError:
        return f"{ENV}={value!r} is not a priority 0..{MAX_PRIORITY}: normal scheduling"
    if priority == 0:
        return None
    why = _set_fifo(priority)
    if why is not None:
        return f"SCHED_FIFO {priority} refused ({why}): normal scheduling"
    return f"SCHED_FIFO priority {priority} (real-time scheduling; every thread started from here inherits it)"


def policy_of(tid: int = 0) -> tuple[str, int]:
    """(policy name, priority) of a thread or process id (0: the calling thread)."""
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    policy = os.sched_getscheduler(tid)
    return names.get(policy, str(policy)), os.sched_getparam(tid).sched_priority


def control_priority(asked: int | None, mode: str) -> tuple[int, str | None]:
    """The launcher's choice: (priority for the control loop's processes, 0 = normal; a line for
    the user or None). Unasked (None): DEFAULT_PRIORITY in real time where this machine allows
    it, else normal with the reason; normal in lockstep, whose processes never wait for a clock
    and would take the CPU from everything else. Asked: exactly that, or ValueError (exit 2)
    with the reason this machine refuses it."""
    if asked is None:
        if mode != "realtime":
            return 0, None
        why = refusal(DEFAULT_PRIORITY)
        if why is not None:
            return 0, (f"scheduling: normal, not real-time: {why} (docs/conventions.md \"Scheduling\"); "
                       f"--rt-priority 0 silences this")
        return DEFAULT_PRIORITY, _using(DEFAULT_PRIORITY)
    check_priority(asked)
    if asked == 0:
        return 0, None
    why = refusal(asked)
    if why is not None:
        raise ValueError(f"--rt-priority {asked}: {why}")
    return asked, _using(asked)


def _using(priority: int) -> str:
    return (f"scheduling: SCHED_FIFO {priority} for the world, the agents and the leader (the control loop) "
            f"and the recorder; --rt-priority 0: normal")
