"""Robot models: how a command for the law's point becomes a robot's inputs, and how a body pose
gives that point (docs/robots.md).

- `single_integrator`: the point is the body, q_i' = u_i; agent i's frame is its fixed R_i.
- `unicycle` through the near-identity map: xi = p + d (cos theta, sin theta). With u in the
  body frame (x forward), v = u_x and omega = u_y / d give xi' = u exactly. The frame turns
  with the robot: R(theta_i).

Wheel-speed saturation scales v and omega by one factor (the curvature omega / v is kept). The
functions take numpy arrays, or Python floats with `maximum=max` (what an agent node runs).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

MODELS = ("single_integrator", "unicycle")
#: a unicycle's optional geometry and limits: the Robot fields a scenario, a preset or a node may set
LIMIT_FIELDS = ("wheel_radius", "axle_length", "max_wheel_speed", "max_linear_speed", "max_angular_speed")
#: published geometry and limits (the Robotarium library's GRITSbot; TurtleBot3 burger's
#: burger.yaml: wheel radius 0.033 m, separation 0.160 m, 0.22 m/s, 2.84 rad/s)
PRESETS = {
    "gritsbot": dict(wheel_radius=0.016, axle_length=0.11, max_wheel_speed=12.5),
    "turtlebot3_burger": dict(wheel_radius=0.033, axle_length=0.16, max_linear_speed=0.22, max_angular_speed=2.84),
}
#: the default projection distance d, as a share of the target's mean edge length
PROJECTION_SHARE = 0.05
#: a driver takes a command within this relative excess of its limits as within them (rounding)
LIMIT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Robot:
    """A robot model and its limits (None: no such limit)."""

    model: str = "single_integrator"
    projection_distance: float = 0.0  # d (unicycle), m
    wheel_radius: float | None = None  # m
    axle_length: float | None = None  # wheel separation, m
    max_wheel_speed: float | None = None  # rad/s
    max_linear_speed: float | None = None  # m/s
    max_angular_speed: float | None = None  # rad/s
    preset: str | None = None
    heading_seed: int | None = None

    @property
    def unicycle(self) -> bool:
        return self.model == "unicycle"

    def problem(self, m: int) -> tuple[str, str] | None:
        """(field, why) of the first way this robot cannot be, in dimension m; None: none. The
        scenario's loader and the agent node both ask it, each for its own error."""
        if self.unicycle and m != 2:
            return "model", f"a unicycle is planar: it needs dimension 2, got {m}"
        if self.unicycle and not self.projection_distance > 0:
            return "projection_distance", f"a unicycle needs one > 0, got {self.projection_distance!r}"
        if self.max_wheel_speed is not None and (self.wheel_radius is None or self.axle_length is None):
            return "max_wheel_speed", "needs wheel_radius and axle_length"
        return None

    @property
    def limited(self) -> bool:
        return self.unicycle and any(x is not None for x in (
            self.max_wheel_speed, self.max_linear_speed, self.max_angular_speed))

    def limits(self) -> tuple:
        """(r wmax, L / 2, vmax, wmax) with None for a missing limit: what `saturate` reads."""
        wheel = None if self.max_wheel_speed is None else self.wheel_radius * self.max_wheel_speed
        return wheel, (None if self.axle_length is None else 0.5 * self.axle_length), \
            self.max_linear_speed, self.max_angular_speed

    def point_speed(self) -> tuple[float, float]:
        """The point speed |u| the limits allow (forward, in every direction), m/s; inf: none."""
        wheel, half, vmax, wmax = self.limits()
        d = self.projection_distance
        fwd, side = math.inf, math.inf
        if wheel is not None:
            fwd, side = wheel, wheel * d / half
        if vmax is not None:
            fwd = min(fwd, vmax)
        if wmax is not None:
            side = min(side, d * wmax)
        if wheel is None:
            return fwd, min(fwd, side)
        # the wheel diamond |u_x| + (L/2d)|u_y| <= r wmax holds a circle of radius r wmax / sqrt(1 + (L/2d)^2)
        return fwd, min(fwd, side, wheel / math.hypot(1.0, half / d))


class Twist(NamedTuple):
    """An agent's command to its robot: v (m/s), omega (rad/s), and whether it was saturated."""

    v: float
    omega: float
    saturated: bool


def saturation_ratio(v, omega, limits, maximum=np.maximum, absolute=abs):
    """max(1, each |input| / its limit): the factor the inputs are divided by (1: within limits)."""
    wheel, half, vmax, wmax = limits
    ratio = 1.0
    if wheel is not None:
        ratio = maximum(ratio, (absolute(v) + half * absolute(omega)) / wheel)
    if vmax is not None:
        ratio = maximum(ratio, absolute(v) / vmax)
    if wmax is not None:
        ratio = maximum(ratio, absolute(omega) / wmax)
    return ratio


def twist(robot: Robot, u) -> Twist:
    """An agent's body-frame command u (u_x, u_y) as its robot's twist, saturated: what a unicycle
    agent publishes (linear.x = v, angular.z = omega). Python floats."""
    v, omega = float(u[0]), float(u[1]) / robot.projection_distance
    if not robot.limited:
        return Twist(v, omega, False)
    ratio = saturation_ratio(v, omega, robot.limits(), max)
    return Twist(v / ratio, omega / ratio, ratio > 1.0)


def twists(robot: Robot, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`twist` for every agent: u (n, 2) in the body frames -> (v, omega) (n, 2), saturated (n,)."""
    vw = np.column_stack([u[:, 0], u[:, 1] / robot.projection_distance])
    if not robot.limited:
        return vw, np.zeros(len(u), dtype=bool)
    ratio = saturation_ratio(vw[:, 0], vw[:, 1], robot.limits(), absolute=np.abs)
    return vw / ratio[:, None], ratio > 1.0


def driver_limit(robot: Robot, vw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What a robot's driver does with commanded twists (n, 2): within the limits (to
    LIMIT_TOLERANCE) they pass unchanged; beyond, they are scaled to the limits and flagged (n,)."""
    if not robot.limited:
        return vw, np.zeros(len(vw), dtype=bool)
    ratio = saturation_ratio(vw[:, 0], vw[:, 1], robot.limits(), absolute=np.abs)
    beyond = ratio > 1.0 + LIMIT_TOLERANCE
    return np.where(beyond[:, None], vw / ratio[:, None], vw), beyond


def at_limit(robot: Robot, vw: np.ndarray) -> np.ndarray:
    """(n,) whether twists (n, 2) reach the limits (to LIMIT_TOLERANCE): how a world that receives
    saturated commands counts them."""
    if not robot.limited:
        return np.zeros(len(vw), dtype=bool)
    return saturation_ratio(vw[:, 0], vw[:, 1], robot.limits(), absolute=np.abs) >= 1.0 - LIMIT_TOLERANCE


def wheel_speeds(robot: Robot, vw: np.ndarray) -> np.ndarray:
    """Right and left wheel speeds (n, 2), rad/s, of twists (n, 2): (v +- omega L/2) / r."""
    half = 0.5 * robot.axle_length
    return np.column_stack([vw[:, 0] + half * vw[:, 1], vw[:, 0] - half * vw[:, 1]]) / robot.wheel_radius


def heading_rotations(heading: np.ndarray) -> np.ndarray:
    """R(theta) (n, 2, 2), body -> world, of headings (n,)."""
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def points(robot: Robot, p: np.ndarray, heading: np.ndarray | None) -> np.ndarray:
    """The law's points of body poses: p itself (single integrator), p + d (cos, sin) (unicycle)."""
    if not robot.unicycle:
        return p
    d = robot.projection_distance
    return p + d * np.stack([np.cos(heading), np.sin(heading)], axis=-1)


def bodies(robot: Robot, xi: np.ndarray, heading: np.ndarray | None) -> np.ndarray:
    """The body positions of points xi: the inverse of `points`."""
    if not robot.unicycle:
        return xi
    d = robot.projection_distance
    return xi - d * np.stack([np.cos(heading), np.sin(heading)], axis=-1)


def frames(robot: Robot, heading: np.ndarray | None, rotations: np.ndarray) -> np.ndarray:
    """Every agent's frame (n, m, m), local -> world: its fixed R_i, or R(theta_i) for a unicycle."""
    return heading_rotations(heading) if robot.unicycle else rotations


def measurement_from_poses(robot: Robot, p: np.ndarray, heading: np.ndarray | None, frame: np.ndarray) -> np.ndarray:
    """An agent's z_ij = R_i^T (xi_j - xi_i) (deg, m) from the body poses of itself (row 0) and its
    neighbours (p (1 + deg, m), headings (1 + deg,) or None), in its frame R_i (m, m), local -> world:
    what the lab interface's pose bridge gives its agent (nodes/pose_bridge.py)."""
    xi = points(robot, p, heading)
    return (xi[1:] - xi[0]) @ frame


def initial_headings(n: int, given, seed: int | None) -> np.ndarray:
    """(n,) headings: each agent's given one (None: not given), the rest uniform in [-pi, pi) from
    `seed` (one draw per agent, given or not, so a given heading never shifts the others), or 0."""
    drawn = np.random.default_rng(seed).uniform(-np.pi, np.pi, size=n) if seed is not None else np.zeros(n)
    return np.array([drawn[k] if g is None else float(g) for k, g in enumerate(given)], dtype=float)
