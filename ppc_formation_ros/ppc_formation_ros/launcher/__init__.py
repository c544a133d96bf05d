"""The orchestration behind scripts/run_formation.py; nothing here imports rclpy (a process's
environment is set before it starts ROS).

- run.py          run_formation(): options -> plan -> processes -> supervision -> results
- options.py      RunOptions: every launch option, checked once
- plan.py         the processes this machine starts, their discovery and environments
- supervisor.py   the poll loop, the agents' exit policy (fail, stop, restart) and the stop
- results.py      DIR/summary.json and DIR/trajectory.npz from the world's truth; the report lines
- parameters.py   every node's parameters from the scenario (DIR/params.yaml)
- processes.py    starting, signalling, restarting and stopping processes
- forkserver.py   the launcher's side of the run's fork server (nodes/forkserver.py)
- environment.py  a unique ROS_DOMAIN_ID per run
- discovery.py    LOCALHOST discovery, a Discovery Server of the run's own, SUBNET across machines
- selection.py    --nodes: the parts of a run one machine starts; the split over hosts
- hosts.py        emulated hosts: network namespaces, veth links, a bridge, nftables loss
- multi_host.py   --hosts K: one partial launch per emulated host, and the run's summary
- viewers.py      the viewer processes: markers and the Foxglove bridge
- executables.py  how a node is started: its installed console script, else python -m
"""
from .options import RunOptions
from .results import RunResult
from .run import run_formation

__all__ = ["RunOptions", "RunResult", "run_formation"]
