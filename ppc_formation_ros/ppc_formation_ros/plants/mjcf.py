"""The MJCF of the two robot bodies (plain text: this module needs no MuJoCo). docs/robots.md
"The MuJoCo plant" describes the models; every number comes from the scenario's `mujoco:` and
`robot:` sections.

- A holonomic base: one body per robot on m slide joints (world x, y[, z]), each with a velocity
  actuator (kv, force limit) and damping; no gravity (a quadrotor's thrust carries its weight).
  Its position is qpos directly (the body sits at the origin, the joints hold the offset).
- A differential drive: a free chassis box centred on the axle's midpoint, two wheels on hinge
  joints with velocity actuators and torque limits, a frictionless caster sphere at each end,
  on a ground plane with the wheels' friction, under gravity.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.plant import MujocoSpec

#: an unstable simulation is not reset to the model's initial state (the plant reports it)
NO_RESET = '<flag autoreset="disable"/>'
#: a differential drive without wheel geometry in its `robot:` section gets TurtleBot3 burger's
DEFAULT_WHEEL_RADIUS = 0.033
DEFAULT_AXLE_LENGTH = 0.16


@dataclass(frozen=True)
class DriveGeometry:
    """A differential drive's wheels, and its chassis and caster drawn around them (m)."""

    wheel_radius: float = DEFAULT_WHEEL_RADIUS
    axle_length: float = DEFAULT_AXLE_LENGTH

    @property
    def chassis_half(self) -> tuple[float, float, float]:
        """The chassis box's half sizes: as long as the axle, 0.7 of it wide, one wheel radius high
        (it clears the ground by half a wheel radius)."""
        return 0.5 * self.axle_length, 0.35 * self.axle_length, 0.5 * self.wheel_radius

    @property
    def wheel_half_width(self) -> float:
        return 0.1 * self.axle_length


def _num(x: float) -> str:
    return repr(float(x))


def _vec(xs) -> str:
    return " ".join(_num(x) for x in xs)


def holonomic_mjcf(names, m: int, radii, spec: MujocoSpec) -> str:
    """n holonomic bodies in m dimensions, spheres of the agents' safety radii (at least 1 cm)."""
    axes = ("1 0 0", "0 1 0", "0 0 1")[:m]
    bodies, actuators = [], []
    for name, radius in zip(names, radii):
        joints = "".join(f'<joint name="{name}_{c}" type="slide" axis="{a}" damping="{_num(spec.damping)}"/>'
                         for c, a in zip("xyz", axes))
        bodies.append(f'<body name="{name}">{joints}<geom name="{name}" type="sphere" '
                      f'size="{_num(max(radius, 0.01))}" mass="{_num(spec.mass)}"/></body>')
        actuators += [f'<velocity name="{name}_{c}" joint="{name}_{c}" kv="{_num(spec.gain)}" forcelimited="true" '
                      f'forcerange="{_num(-spec.force_limit)} {_num(spec.force_limit)}"/>' for c in "xyz"[:m]]
    return (f'<mujoco model="holonomic"><option timestep="{_num(spec.timestep)}" gravity="0 0 0" '
            f'integrator="implicitfast">{NO_RESET}</option><worldbody>{"".join(bodies)}</worldbody>'
            f'<actuator>{"".join(actuators)}</actuator></mujoco>')


def _chassis(name: str, g: DriveGeometry, spec: MujocoSpec) -> str:
    """The chassis box, centred on the axle (so that driving torques cannot tip it), with its
    inertia when the scenario gives it, and a frictionless caster sphere at each end."""
    hx, hy, hz = g.chassis_half
    r = g.wheel_radius
    inertial = ""
    mass = f' mass="{_num(spec.chassis_mass)}"'
    if spec.chassis_inertia is not None:
        inertial = f'<inertial pos="0 0 0" mass="{_num(spec.chassis_mass)}" diaginertia="{_vec(spec.chassis_inertia)}"/>'
        mass = ""
    caster_r = 0.5 * r
    casters = "".join(f'<geom name="{name}_caster_{end}" type="sphere" size="{_num(caster_r)}" pos="{_num(x)} 0 '
                      f'{_num(caster_r - r)}" mass="0.001" condim="1" priority="1"/>'
                      for end, x in (("front", 0.8 * hx), ("back", -0.8 * hx)))
    return f'{inertial}<geom name="{name}_chassis" type="box" size="{_vec((hx, hy, hz))}"{mass}/>{casters}'


def _wheel(name: str, side: str, y: float, g: DriveGeometry, spec: MujocoSpec) -> str:
    w = g.wheel_half_width
    joint = f'<joint name="{name}_{side}" type="hinge" axis="0 1 0" armature="{_num(spec.wheel_armature)}"/>'
    geom = (f'<geom name="{name}_{side}" type="cylinder" size="{_num(g.wheel_radius)}" '
            f'fromto="0 {_num(-w)} 0 0 {_num(w)} 0" mass="{_num(spec.wheel_mass)}" {_friction(spec)}/>')
    return f'<body name="{name}_{side}" pos="0 {_num(y)} 0">{joint}{geom}</body>'


def _friction(spec: MujocoSpec) -> str:
    """Sliding friction, and MuJoCo's default torsional and rolling friction."""
    return f'friction="{_num(spec.friction)} 0.005 0.0001"'


def differential_drive_mjcf(names, headings, positions, g: DriveGeometry, spec: MujocoSpec) -> str:
    """n differential drives on a ground plane, each at its initial (x, y) and heading."""
    bodies, actuators = [], []
    for name, th, (x, y) in zip(names, headings, positions):
        quat = (np.cos(0.5 * th), 0.0, 0.0, np.sin(0.5 * th))
        half = 0.5 * g.axle_length
        bodies.append(f'<body name="{name}" pos="{_vec((x, y, g.wheel_radius))}" quat="{_vec(quat)}">'
                      f'<freejoint name="{name}"/>{_chassis(name, g, spec)}'
                      f'{_wheel(name, "right", -half, g, spec)}{_wheel(name, "left", half, g, spec)}</body>')
        actuators += [f'<velocity name="{name}_{side}" joint="{name}_{side}" kv="{_num(spec.wheel_gain)}" '
                      f'forcelimited="true" forcerange="{_num(-spec.torque_limit)} {_num(spec.torque_limit)}"/>'
                      for side in ("right", "left")]
    ground = f'<geom name="ground" type="plane" size="0 0 1" {_friction(spec)}/>'
    return (f'<mujoco model="differential_drive"><option timestep="{_num(spec.timestep)}" integrator="implicitfast">'
            f'{NO_RESET}</option><worldbody>{ground}{"".join(bodies)}</worldbody>'
            f'<actuator>{"".join(actuators)}</actuator></mujoco>')
