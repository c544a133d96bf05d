"""The launcher's viewer processes: the markers node (/formation/markers, whenever the run is
recorded or streamed, so that every bag holds the markers; a recorded run's rides in the
recorder's process, `recorder --markers`) and the Foxglove WebSocket bridge (`--foxglove
[PORT]`). Their parameters go into the run's params.yaml."""
from __future__ import annotations

from pathlib import Path

from ppc_formation_msgs_py import topics

from ..core.scenario import Scenario

MARKERS_RATE_HZ = 20.0  # MarkerArrays per second of sim time
FOXGLOVE_DEFAULT_PORT = 8765


def viewer_parameters(sc: Scenario, markers: bool, foxglove_port: int | None, stats: Path, lab: bool = False) -> dict:
    """`stats`: the directory of the nodes' drop counts (the markers node's are added up too);
    `lab`: the markers draw from the lab interface's poses."""
    params = {}
    if markers:
        params["/markers"] = {"ros__parameters": {"scenario": str(Path(sc.source).resolve()),
                                                  "rate_hz": MARKERS_RATE_HZ, "control_rate_hz": float(sc.rate_hz),
                                                  "use_sim_time": True, "robot_model": sc.robot.model,
                                                  "projection_distance": float(sc.robot.projection_distance),
                                                  "interface": "lab" if lab else "ours",
                                                  "stats_file": str(stats / "markers.json")}}
    if foxglove_port is not None:
        params["/foxglove_bridge"] = {"ros__parameters": {"port": int(foxglove_port), "name": sc.name}}
    return params


def recorded_viewer_topics(markers: bool) -> list[str]:
    """Viewer topics the recorder must subscribe to before the world starts."""
    return [topics.FORMATION_MARKERS] if markers else []


def start_viewers(start, common: list[str], env: dict, logs: Path, markers: bool, foxglove_port: int | None) -> list:
    """Start them with the launcher's `start(name, module, ros_args, env, logs)`."""
    procs = []
    if markers:
        procs.append(start("markers", "ppc_formation_ros.nodes.markers", common, env, logs))
    if foxglove_port is not None:
        procs.append(start("foxglove_bridge", "ppc_formation_ros.nodes.foxglove_bridge", common, env, logs))
    return procs
