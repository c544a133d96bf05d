"""The plant interface, and the kinematic plants behind it (docs/robots.md "Plants").

A plant holds no state of its own: `step(state, t0, t1, inputs, delta) -> state` advances a
state over one zero-order-hold period, and `pose(state)` reads the bodies' poses from it. The
offline `sampled` method and the world node call the same plant the same way, so a lockstep run
equals its offline twin on every plant.

- `KinematicSingleIntegrator`: state q (n, m); inputs the world-frame velocities (n, m);
  q' = u + delta(t), exact for any sum-of-sinusoids delta (it is `plant_step`).
- `KinematicUnicycle`: state (n, 3) = (x, y, theta); inputs the twists (v, omega) (n, 2);
  p' = v (cos theta, sin theta) + delta(t), theta' = omega. The held twist drives an arc,
  integrated in closed form, and the disturbance's exact integral adds to p.

`delta`, when the caller has it, is the disturbance's integral over [t0, t1] (PeriodIntegrals);
the MuJoCo plants (ppc_formation_ros.plants) take the disturbance as a force and ignore it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .disturbance import Profile
from .robots import Robot

KINDS = ("kinematic", "mujoco")


class Pose(NamedTuple):
    """The bodies' poses: positions p (n, m), world frame, and headings (n,) (None: no heading)."""

    p: np.ndarray
    heading: np.ndarray | None


@dataclass(frozen=True)
class MujocoSpec:
    """The MuJoCo plant's parameters (config/README.md "mujoco"); None: the model's default."""

    timestep: float = 0.0005  # s, physics step: the control period is a whole number of them
    mass: float = 1.0  # holonomic body, kg
    gain: float = 100.0  # holonomic velocity actuator kv, N s/m
    force_limit: float = 500.0  # holonomic actuator force limit, N
    damping: float = 0.0  # holonomic slide-joint damping, N s/m
    chassis_mass: float = 1.0  # differential drive, kg
    chassis_inertia: tuple | None = None  # (Ixx, Iyy, Izz) kg m^2; None: from the chassis box
    wheel_mass: float = 0.05  # kg, each
    wheel_armature: float = 0.0  # the motor's rotor inertia at each wheel, kg m^2
    wheel_gain: float = 0.1  # wheel velocity actuator kv, N m s/rad
    torque_limit: float = 1.5  # N m, each wheel
    friction: float = 1.0  # wheel-ground sliding friction coefficient
    disturbance_gain: float | None = None  # N s/m: F_i = c delta_i(t); None: the model's (docs/robots.md)


def plant_step(q: np.ndarray, t0: float, t1: float, u_world: np.ndarray, disturbance: Profile,
               delta: np.ndarray | None = None) -> np.ndarray:
    """One zero-order-hold period of q' = u + delta(t): exact for any sum-of-sinusoids delta.
    `delta`: the disturbance's integral over [t0, t1] when the caller has it (PeriodIntegrals)."""
    return q + (t1 - t0) * u_world + (disturbance.integral(t0, t1) if delta is None else delta)


def arc_step(pose: np.ndarray, h: float, vw: np.ndarray) -> np.ndarray:
    """(x, y, theta) (n, 3) after h seconds at constant twists (n, 2): the exact arc. The chord is
    v h sin(omega h / 2) / (omega h / 2) along the mid-period heading (np.sinc: also at omega = 0)."""
    theta = pose[:, 2]
    half = 0.5 * h * vw[:, 1]
    chord = h * vw[:, 0] * np.sinc(half / np.pi)
    mid = theta + half
    return np.column_stack([pose[:, 0] + chord * np.cos(mid), pose[:, 1] + chord * np.sin(mid),
                            theta + h * vw[:, 1]])


class KinematicSingleIntegrator:
    """q' = u + delta(t): the paper's plant (eq. singledyn)."""

    kind = "kinematic"

    def __init__(self, robot: Robot, disturbance: Profile):
        self.robot, self.disturbance = robot, disturbance

    def initial_state(self, pose: Pose) -> np.ndarray:
        return np.array(pose.p, dtype=float)

    def step(self, state, t0: float, t1: float, inputs: np.ndarray, delta: np.ndarray | None = None) -> np.ndarray:
        return plant_step(state, t0, t1, inputs, self.disturbance, delta)

    def pose(self, state) -> Pose:
        return Pose(state, None)


class KinematicUnicycle:
    """p' = v (cos theta, sin theta) + delta(t), theta' = omega."""

    kind = "kinematic"

    def __init__(self, robot: Robot, disturbance: Profile):
        self.robot, self.disturbance = robot, disturbance

    def initial_state(self, pose: Pose) -> np.ndarray:
        return np.column_stack([pose.p, pose.heading]).astype(float)

    def step(self, state, t0: float, t1: float, inputs: np.ndarray, delta: np.ndarray | None = None) -> np.ndarray:
        out = arc_step(state, t1 - t0, inputs)
        out[:, :2] += self.disturbance.integral(t0, t1) if delta is None else delta
        return out

    def pose(self, state) -> Pose:
        return Pose(state[:, :2], state[:, 2])

    def rate(self, state: np.ndarray, vw: np.ndarray, disturbance: np.ndarray) -> np.ndarray:
        """The state's time derivative (n, 3) at twists vw (n, 2) and the disturbance's value (n, 2)."""
        theta = state[:, 2]
        return np.column_stack([vw[:, 0] * np.cos(theta) + disturbance[:, 0],
                                vw[:, 0] * np.sin(theta) + disturbance[:, 1], vw[:, 1]])


def kinematic_plant(robot: Robot, disturbance: Profile):
    """The kinematic plant of a robot model."""
    return (KinematicUnicycle if robot.unicycle else KinematicSingleIntegrator)(robot, disturbance)
