"""Plants we did not write: MuJoCo physics behind the core's plant interface (core/plant.py).
Imported only when a scenario asks for `plant: mujoco`; the core never imports this package.

- mjcf.py          the MJCF of the holonomic base and the differential drive (plain text)
- mujoco_plant.py  MujocoPlant: step(state, t0, t1, inputs) on MuJoCo, deterministic on one thread
"""
from __future__ import annotations

from ..core.errors import ScenarioError
from ..core.plant import kinematic_plant

#: the package, and the version requirements.txt pins
MUJOCO = "mujoco==4.2.0"


def make_plant(sc):
    """The scenario's plant: its robot's kinematic plant, or MuJoCo (`plant: mujoco`). Without the
    mujoco package: ScenarioError, one line naming it."""
    if sc.plant == "kinematic":
        return kinematic_plant(sc.robot, sc.scaled_disturbance())
    try:
        from .mujoco_plant import MujocoPlant
    except ModuleNotFoundError as exc:
        if exc.name != "mujoco":
            raise
        raise ScenarioError("plant", f"mujoco needs the Python package mujoco, which is not installed "
                                     f"(pip install {MUJOCO})") from None
    return MujocoPlant(sc)
