"""Every node of a run in one process and one executor: `run_formation --single-process`, the
way ROS 2 composes component nodes into one container process.

The nodes are the same classes, each in its own namespace with its own parameters and topics:
the world, the agents (`--agents 1,2,...`), the leader (`--leader`), the recorder (`--recorder`),
the markers (`--markers`) and the agents' pose bridges of the lab interface (`--bridge`). Only the process is shared, so a lockstep step crosses no process
boundary: Fast DDS delivers between the writers and readers of one participant without a
transport, and no other process is woken. What a robot of its own would see is unchanged; what
a one-process run cannot show is a robot's process failing apart from the others, so the
launcher takes only `--on-agent-exit fail` with it (docs/conventions.md "Process layout").

The process ends once the world is done, and the recorder if there is one (it holds the last
message of every topic then: nodes/recorder.py); it fails as soon as any of its nodes fails.
The agents, the leader and the markers do not decide the end: an agent's own end waits for the
readers of its writers to leave (nodes/agent.py), and here the world's readers leave only with
the process.
"""
from __future__ import annotations

import sys

from .spin import exit_process, run_nodes

USAGE = "usage: container [--agents 1,2,...] [--leader] [--recorder] [--markers] [--bridge] --ros-args ..."


def parse(plain: list[str]) -> dict:
    """The nodes asked for (`plain`: the arguments without the ROS ones, program name first).
    ValueError for anything else."""
    from .agent import parse_agent_ids

    out = dict(agents=[], leader=False, recorder=False, markers=False)
    it = iter(plain[1:])
    for arg in it:
        if arg == "--agents":
            out["agents"] = parse_agent_ids(next(it, ""))
        elif arg in ("--leader", "--recorder", "--markers", "--bridge"):  # bridge: only when asked for
            out[arg[2:]] = True
        else:
            raise ValueError(f"unknown argument {arg!r}")
    return out


def main(args=None):
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if args is None else args
    try:
        asked = parse(remove_ros_args(argv))
    except ValueError as err:
        print(f"error: {err}\n{USAGE}", file=sys.stderr)
        sys.exit(2)
    from .agent import agent_factories, bridge_factories
    from .world import WorldNode

    deciding = [WorldNode]
    companions = agent_factories(asked["agents"])
    if asked.get("bridge"):
        companions += bridge_factories(asked["agents"])
    recorder = markers = None
    if asked["recorder"] and asked["markers"]:
        from .recorder import with_markers

        recorder, markers = with_markers()  # the markers drawn from what the recorder takes
    elif asked["recorder"]:
        from .recorder import RecorderNode as recorder
    elif asked["markers"]:
        from .markers import MarkersNode as markers
    if recorder is not None:
        deciding.append(recorder)
    if asked["leader"]:
        from .leader import LeaderNode

        companions.append(LeaderNode)
    if markers is not None:
        companions.append(markers)
    exit_process(run_nodes(deciding, argv, companions=companions))


if __name__ == "__main__":
    main()
