"""The MuJoCo plant: the kinematic plants' interface (core/plant.py) on physics (docs/robots.md).

The state is MuJoCo's integration state (mjSTATE_INTEGRATION: time, positions, velocities,
actuator and applied inputs, the solver's warm start) as one float array, so a step depends on
its arguments only: the world node and the offline `sampled` method, stepping the same states
with the same inputs, get the same bits. Each control period is a whole number of physics steps
(mujoco.timestep); over it the inputs are held, and the disturbance is the force
F_i = c delta_i(t) at the robot's body, evaluated at every physics step.
"""
from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from ..core.plant import Pose
from ..core.simulate import FunnelExit
from .mjcf import DriveGeometry, differential_drive_mjcf, holonomic_mjcf

STATE = mujoco.mjtState.mjSTATE_INTEGRATION
#: the warnings of an unstable simulation (non-finite or huge accelerations, positions, velocities)
UNSTABLE = tuple(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
                                  mujoco.mjtWarning.mjWARN_BADQVEL))
#: MuJoCo's newest warning text: the plant reports it instead of MuJoCo printing it
_WARNINGS: list[str] = []
mujoco.set_mju_user_warning(lambda text: (_WARNINGS.clear(), _WARNINGS.append(text)))


class PlantUnstable(FunnelExit):
    """The physics became unstable (MuJoCo's warning names where): the run cannot go on."""


class MujocoPlant:
    """A scenario's robots in MuJoCo: holonomic bases (inputs: world velocities (n, m)), or
    differential drives for `model: unicycle` (inputs: twists (v, omega) (n, 2))."""

    kind = "mujoco"

    def __init__(self, sc):
        spec, self.n, self.m = sc.mujoco, sc.n, sc.m
        self.robot, self.disturbance = sc.robot, sc.scaled_disturbance()
        self.drive = sc.robot.unicycle
        if self.drive:
            self.geometry = DriveGeometry(sc.robot.wheel_radius or DriveGeometry.wheel_radius,
                                          sc.robot.axle_length or DriveGeometry.axle_length)
            self.wheels = dataclasses.replace(sc.robot, wheel_radius=self.geometry.wheel_radius,
                                              axle_length=self.geometry.axle_length)
            pose = sc.initial_pose()
            xml = differential_drive_mjcf(sc.names, pose.heading, pose.p, self.geometry, spec)
            default_gain = 2.0 * spec.wheel_gain / self.geometry.wheel_radius ** 2
        else:
            xml = holonomic_mjcf(sc.names, sc.m, sc.r_s, spec)
            default_gain = spec.gain + spec.damping
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.force_gain = default_gain if spec.disturbance_gain is None else spec.disturbance_gain
        self.bodies = np.array([self.model.body(name).id for name in sc.names])
        self.size = mujoco.mj_stateSize(self.model, STATE)
        self.qpos = slice(1, 1 + self.model.nq)  # the state's layout: time, then qpos, ...
        self.timestep = spec.timestep

    def _state(self) -> np.ndarray:
        out = np.empty(self.size)
        mujoco.mj_getState(self.model, self.data, out, STATE)
        return out

    def initial_state(self, pose: Pose) -> np.ndarray:
        """The robots at rest at `pose` (the MJCF already places a differential drive there)."""
        mujoco.mj_resetData(self.model, self.data)
        if not self.drive:
            self.data.qpos[:] = np.asarray(pose.p, dtype=float).ravel()
        mujoco.mj_forward(self.model, self.data)
        return self._state()

    def _controls(self, inputs: np.ndarray) -> np.ndarray:
        """The actuators' velocity targets: the world velocities, or the wheel speeds (right, left)."""
        if not self.drive:
            return np.asarray(inputs, dtype=float).ravel()
        from ..core.robots import wheel_speeds

        return wheel_speeds(self.wheels, np.asarray(inputs, dtype=float)).ravel()

    def step(self, state, t0: float, t1: float, inputs: np.ndarray, delta=None) -> np.ndarray:
        """The state after [t0, t1] with `inputs` held; `delta` (a disturbance integral) is unused."""
        model, data = self.model, self.data
        mujoco.mj_setState(model, data, state, STATE)
        n_sub = max(1, int(round((t1 - t0) / self.timestep)))
        data.ctrl[:] = self._controls(inputs)
        forces = None
        if not self.disturbance.is_zero:
            ts = t0 + (t1 - t0) / n_sub * np.arange(n_sub)
            forces = self.force_gain * self.disturbance.values(ts)  # (n_sub, n, m)
        for s in range(n_sub):
            if forces is not None:
                data.xfrc_applied[self.bodies, :self.m] = forces[s]
            mujoco.mj_step(model, data)
        if any(data.warning[w].number for w in UNSTABLE):
            raise PlantUnstable(f"the MuJoCo plant became unstable in [{t0:.6g}, {t1:.6g}] s: "
                                f"{_WARNINGS[-1] if _WARNINGS else 'non-finite state'}")
        return self._state()

    def pose(self, state) -> Pose:
        qpos = state[self.qpos]
        if not self.drive:
            return Pose(qpos.reshape(self.n, self.m), None)
        block = qpos.reshape(self.n, -1)  # per robot: x, y, z, quaternion (w, x, y, z), two wheel angles
        w, x, y, z = block[:, 3], block[:, 4], block[:, 5], block[:, 6]
        return Pose(block[:, :2], np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))
