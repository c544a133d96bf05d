"""The orchestration behind scripts/run_formation.py: a run's processes, their environment and
discovery, their parameters, and the supervision of the run (exit policies, the run directory).

- environment.py  a unique ROS_DOMAIN_ID per run, LOCALHOST discovery
- discovery.py    a Fast DDS Discovery Server of the run's own, past what LOCALHOST can hold
- parameters.py   every node's parameters, from the scenario (DIR/params.yaml)
- processes.py    starting, signalling and stopping processes
- run.py          run_formation(): start, supervise (fail/stop/restart), stop, write DIR

Nothing here imports rclpy: the environment must be set before a process starts ROS.
"""
from .run import RunResult, run_formation

__all__ = ["RunResult", "run_formation"]
