"""Scenario YAML -> a validated, frozen `Scenario`. Every problem is one `ScenarioError` line.

The schema is documented in config/README.md; keep the two in step.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import yaml

from . import funnel as fn
from .channel import Channel, ceil_steps
from .disturbance import Profile, parse_profile
from .errors import ScenarioError
from .formation import Formation, edge_vectors, rigidity_report
from .laws import LAWS, RobustParams
from .plant import KINDS as PLANTS
from .plant import MujocoSpec, Pose
from .robots import LIMIT_FIELDS, MODELS, PRESETS, PROJECTION_SHARE, Robot, bodies, initial_headings

METHODS = ("continuous", "sampled")
TOP_KEYS = {"name", "description", "dimension", "agents", "radii", "target", "edges", "performance",
            "controller", "disturbance", "leader", "simulation", "frame_seed", "channel", "robot", "plant",
            "mujoco"}
AGENT_KEYS = {"id", "initial", "safety_radius", "sensing_radius", "initial_heading", "name"}
ROBOT_KEYS = {"model", "projection_distance", "preset", *LIMIT_FIELDS, "heading_seed"}
#: a robot's name is a ROS name token: a letter, then letters, digits and single underscores
ROBOT_NAME = re.compile(r"[A-Za-z](?:_?[A-Za-z0-9])*")


@dataclass(frozen=True, eq=False)
class Scenario:
    name: str
    formation: Formation
    q0: np.ndarray  # (n, m) initial world positions of the law's points (a unicycle's xi_i(0))
    r_s: np.ndarray  # (n,) safety (geometric) radii
    r_c: np.ndarray  # (n,) sensing radii
    performance: fn.PerformanceSpec
    law: str
    k_ppc: float
    k_conventional: float
    robust: RobustParams
    disturbance: Profile  # unscaled; the run uses disturbance.scaled(disturbance_scale)
    disturbance_scale: float
    #: a declared bound on ||delta_i(t)|| in m/s (for real robots), or None: use the model
    disturbance_bound: float | None
    leader: int | None  # agent id, or None
    v_d: Profile | None  # (m,) desired centroid velocity
    duration: float
    rate_hz: float
    method: str
    frame_seed: int | None
    source: str = ""
    #: the delay of every measurement and command (core/channel.py); zero: none
    channel: Channel = Channel()
    #: the aware law's declared loop-delay bound in s (performance.delay_bound_ms): its loop
    #: stays stable for any total delay (measurement + command) up to this
    delay_bound_s: float = 0.0
    robot: Robot = Robot()
    #: (n,) initial headings (unicycle; zeros otherwise)
    headings0: np.ndarray | None = None
    #: (n,) robot names: robot_<i> unless the scenario names an agent
    names: tuple = ()
    plant: str = "kinematic"
    mujoco: MujocoSpec = MujocoSpec()

    @property
    def n(self) -> int:
        return self.formation.n

    @property
    def m(self) -> int:
        return self.formation.m

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def steps(self) -> int:
        """Number of control periods in the run: N = round(duration * rate)."""
        return int(round(self.duration * self.rate_hz))

    def edge_radii(self):
        """(r_sij, r_cij) per edge, by the scenario's rc_rule."""
        i, j = self.formation.edge_index
        return fn.combined_radii(self.r_s[i], self.r_s[j], self.r_c[i], self.r_c[j],
                                 self.performance.rc_rule)

    def initial_funnel(self) -> fn.Funnel:
        """Algorithm 1 at t = 0, from the initial world positions (as every agent computes it)."""
        q = self.q0
        e0 = np.linalg.norm(edge_vectors(q, self.formation.edge_index), axis=1) - self.formation.d
        r_sij, r_cij = self.edge_radii()
        return fn.funnel_from_initial_errors(e0, self.formation.d, r_sij, r_cij, self.performance)

    @property
    def delay_bound_steps(self) -> int:
        """The declared delay bound in whole control periods, rounded up."""
        return ceil_steps(self.delay_bound_s, self.rate_hz)

    @cached_property
    def gain_cap_scale(self) -> float:
        """c of the sampled-data-aware law's gain cap (laws.gain_cap_scale), from q* and the graph,
        with the fastest mode laws.delay_kappa(delay_bound_steps) (KAPPA without a delay bound)."""
        from .laws import delay_kappa, gain_cap_scale

        return gain_cap_scale(self.formation, delay_kappa(self.delay_bound_steps))

    def k_for(self, law: str | None = None) -> float:
        law = law or self.law
        return {"ppc": self.k_ppc, "ppc_exact": self.k_ppc, "conventional": self.k_conventional,
                "robust_conventional": self.robust.k}[law]

    def scaled_disturbance(self) -> Profile:
        return self.disturbance.scaled(self.disturbance_scale)

    def initial_pose(self) -> Pose:
        """The bodies' poses at t = 0: q0 holds the law's points, a unicycle's body is d behind."""
        if not self.robot.unicycle:
            return Pose(self.q0, None)
        return Pose(bodies(self.robot, self.q0, self.headings0), self.headings0)

    def with_overrides(self, *, law=None, disturbance_scale=None, method=None, rate_hz=None,
                       duration=None, frame_seed=None, channel: Channel | None = None,
                       delay_bound_s=None, robot_model=None, projection_distance=None, plant=None) -> "Scenario":
        """A copy with command-line overrides, validated like the YAML fields they replace."""
        changes = _robot_overrides(self, robot_model, projection_distance)
        if plant is not None:
            changes["plant"] = _choice(plant, PLANTS, "plant")
        if law is not None:
            if law not in LAWS:
                raise ScenarioError("controller.law", f"must be one of {list(LAWS)}, got {law!r}")
            changes["law"] = law
        if disturbance_scale is not None:
            changes["disturbance_scale"] = _finite(disturbance_scale, "disturbance.scale", nonneg=True)
        if method is not None:
            if method not in METHODS:
                raise ScenarioError("simulation.method", f"must be one of {list(METHODS)}, got {method!r}")
            changes["method"] = method
        if rate_hz is not None:
            changes["rate_hz"] = _finite(rate_hz, "simulation.rate_hz", positive=True)
        if duration is not None:
            changes["duration"] = _finite(duration, "simulation.duration", positive=True)
        if frame_seed is not None:
            changes["frame_seed"] = _seed(frame_seed, "frame_seed")
        if channel is not None:
            if not isinstance(channel, Channel):
                raise ScenarioError("channel", f"must be a Channel, got {type(channel).__name__}")
            changes["channel"] = channel
        if delay_bound_s is not None:
            changes["delay_bound_s"] = _finite(delay_bound_s, "performance.delay_bound_ms", nonneg=True)
        out = dataclasses.replace(self, **changes)
        _check_steps(out)
        _check_plant(out)
        return out


def _robot_overrides(sc: Scenario, model, projection_distance) -> dict:
    """The robot changes of `with_overrides`: a model (a unicycle gets the default d if it had
    none) and a projection distance."""
    if model is None and projection_distance is None:
        return {}
    robot = sc.robot
    if model is not None:
        robot = dataclasses.replace(robot, model=_choice(model, MODELS, "robot.model"))
    if projection_distance is not None:
        robot = dataclasses.replace(robot, projection_distance=_finite(
            projection_distance, "robot.projection_distance", positive=True))
    if robot.unicycle and robot.projection_distance <= 0:
        robot = dataclasses.replace(robot, projection_distance=PROJECTION_SHARE * float(np.mean(sc.formation.d)))
    _check_robot(robot, sc.m)
    return dict(robot=robot)


# ------------------------------------------------------------------------------------ helpers

def _finite(v, field, positive=False, nonneg=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScenarioError(field, f"must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ScenarioError(field, f"must be finite, got {v}")
    if positive and v <= 0:
        raise ScenarioError(field, f"must be > 0, got {v}")
    if nonneg and v < 0:
        raise ScenarioError(field, f"must be >= 0, got {v}")
    return v


def _seed(v, field):
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ScenarioError(field, f"must be a non-negative integer or null, got {v!r}")
    return v


def _vector(v, m, field) -> np.ndarray:
    if not isinstance(v, (list, tuple)) or len(v) != m:
        raise ScenarioError(field, f"must be a list of {m} numbers (dimension is {m}), got {v!r}")
    return np.array([_finite(x, f"{field}[{k}]") for k, x in enumerate(v)])


def _mapping(data, field, allowed) -> dict:
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ScenarioError(field, f"must be a mapping, got {type(data).__name__}")
    extra = set(data) - set(allowed)
    if extra:
        raise ScenarioError(field, f"unknown key(s) {sorted(map(str, extra))}; allowed: {sorted(allowed)}")
    return data


def _check_steps(s: Scenario) -> None:
    n = s.duration * s.rate_hz
    if s.method == "sampled" and abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise ScenarioError("simulation.duration",
                            f"duration x rate_hz must be a whole number of periods, got {n:.6g}")
    # whole steps of delay are checked where they are needed (Channel.step_delays: the offline
    # method and lockstep); real time delays by wall time


def _channel(data) -> Channel:
    """The `channel:` section: delay_ms, jitter_ms (>= 0) and seed (a non-negative integer)."""
    c = _mapping(data, "channel", {"delay_ms", "jitter_ms", "seed"})
    return Channel(delay_s=_finite(c.get("delay_ms", 0.0), "channel.delay_ms", nonneg=True) / 1e3,
                   jitter_s=_finite(c.get("jitter_ms", 0.0), "channel.jitter_ms", nonneg=True) / 1e3,
                   seed=c.get("seed", 0))  # Channel checks the seed


def _target(data, n, m) -> np.ndarray:
    field = "target"
    if not isinstance(data, dict) or len(data) != 1:
        raise ScenarioError(field, "must have exactly one of `positions`, `distances`, `regular_polygon`")
    (kind, v), = data.items()
    if kind == "positions":
        if not isinstance(v, list) or len(v) != n:
            raise ScenarioError("target.positions", f"must list {n} positions (one per agent)")
        return np.array([_vector(p, m, f"target.positions[{k}]") for k, p in enumerate(v)])
    if kind == "regular_polygon":
        v = _mapping(v, "target.regular_polygon", {"circumradius"})
        if m != 2:
            raise ScenarioError("target.regular_polygon", "needs dimension 2")
        r = _finite(v.get("circumradius"), "target.regular_polygon.circumradius", positive=True)
        ang = 2.0 * np.pi * np.arange(n) / n
        return r * np.column_stack([np.cos(ang), np.sin(ang)])
    if kind == "distances":
        return _embed_distances(v, n, m)
    raise ScenarioError(field, f"unknown target kind {kind!r}; expected positions, distances or regular_polygon")


def _embed_distances(v, n, m) -> np.ndarray:
    """Classical multidimensional scaling of a complete distance table "i-j": d."""
    field = "target.distances"
    if not isinstance(v, dict):
        raise ScenarioError(field, 'must map every pair "i-j" (i < j) to its distance')
    dist = np.full((n, n), np.nan)
    np.fill_diagonal(dist, 0.0)
    for key, val in v.items():
        parts = str(key).split("-")
        try:
            i, j = (int(p) for p in parts)
        except ValueError:
            raise ScenarioError(f"{field}.{key}", 'keys must read "i-j" with agent ids') from None
        if not (1 <= i <= n and 1 <= j <= n) or i == j:
            raise ScenarioError(f"{field}.{key}", f"unknown agent id or i == j (agents are 1..{n})")
        if not np.isnan(dist[i - 1, j - 1]):
            raise ScenarioError(f"{field}.{key}", "pair given twice")
        dist[i - 1, j - 1] = dist[j - 1, i - 1] = _finite(val, f"{field}.{key}", positive=True)
    if np.isnan(dist).any():
        i, j = np.argwhere(np.isnan(dist))[0] + 1
        raise ScenarioError(field, f'missing pair "{min(i, j)}-{max(i, j)}": every pair is needed to fix the shape')
    c = np.eye(n) - np.ones((n, n)) / n
    gram = -0.5 * c @ (dist ** 2) @ c
    w, vec = np.linalg.eigh(gram)
    order = np.argsort(w)[::-1]
    w, vec = w[order], vec[:, order]
    q = vec[:, :m] * np.sqrt(np.clip(w[:m], 0.0, None))
    recon = np.sqrt(((q[:, None, :] - q[None, :, :]) ** 2).sum(-1))
    err = np.max(np.abs(recon - dist))
    if err > 1e-9 * max(1.0, dist.max()):
        raise ScenarioError(field, f"the distances are not realizable in {m}D (embedding error {err:.3g})")
    return q


# --------------------------------------------------------------------------------------- load

def read_scenario_text(path: str | Path) -> str:
    """A scenario file's YAML text; ScenarioError (one line) if it cannot be read or is not text."""
    try:
        return Path(path).read_text()
    except OSError as exc:
        raise ScenarioError(str(path), f"cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ScenarioError(str(path), "not a text (UTF-8) file: a scenario is YAML") from None


def load_scenario(path: str | Path) -> Scenario:
    return scenario_from_text(read_scenario_text(path), source=str(path))


def scenario_from_text(text: str, source: str = "") -> Scenario:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(source or "scenario", f"invalid YAML: {str(exc).splitlines()[0]}") from None
    return scenario_from_dict(data, source=source)


def scenario_from_dict(data, source: str = "", check_rigidity: bool = True) -> Scenario:
    """A validated Scenario from YAML data. `check_rigidity=False` skips the SVD rank tests of
    R(q*) and R(q(0)), O((mn)^3), for synthetic formations rigid by construction; the edge
    count is still checked."""
    data = _mapping(data, "scenario", TOP_KEYS)
    m = data.get("dimension")
    if m not in (2, 3) or isinstance(m, bool):
        raise ScenarioError("dimension", f"must be 2 or 3, got {m!r}")
    q0, r_s, r_c = _agents(data, m)
    n = len(q0)
    edges = _edges(data.get("edges"), n)
    formation = _formation(_target(data.get("target"), n, m), edges, q0, check_rigidity)
    robot = _robot(data.get("robot"), m, formation)
    headings0, names = _agent_extras(data["agents"], robot)
    perf, delay_bound_s = _performance(data.get("performance"))
    law, k_ppc, k_conventional, robust = _controller(data.get("controller"))
    dist = _mapping(data.get("disturbance"), "disturbance", {"scale", "components", "bound"})
    disturbance = parse_profile(dist.get("components"), n=n, m=m, path="disturbance.components")
    leader, v_d = _leader(data.get("leader"), n, m)
    duration, rate_hz, method = _simulation(data.get("simulation"))
    s = Scenario(
        name=str(data.get("name") or Path(source).stem or "scenario"),
        formation=formation, q0=q0, r_s=r_s, r_c=r_c, performance=perf, law=law, k_ppc=k_ppc,
        k_conventional=k_conventional, robust=robust, disturbance=disturbance,
        disturbance_scale=_finite(dist.get("scale", 1.0), "disturbance.scale", nonneg=True),
        disturbance_bound=(None if dist.get("bound") is None
                           else _finite(dist.get("bound"), "disturbance.bound", nonneg=True)),
        leader=leader, v_d=v_d, duration=duration, rate_hz=rate_hz, method=method,
        frame_seed=_seed(data.get("frame_seed"), "frame_seed"), source=source,
        channel=_channel(data.get("channel")), delay_bound_s=delay_bound_s, robot=robot, headings0=headings0,
        names=names, plant=_choice(data.get("plant", "kinematic"), PLANTS, "plant"),
        mujoco=_mujoco(data.get("mujoco")))
    _check_steps(s)
    _check_plant(s)
    _check_edges(s)
    return s


def _agents(data, m):
    """q(0) (n, m), r_s (n,) and r_c (n,) from `agents:` and the `radii:` defaults."""
    agents = data.get("agents")
    if not isinstance(agents, list) or len(agents) < m + 1:
        raise ScenarioError("agents", f"must list at least {m + 1} agents in {m}D")
    n = len(agents)
    radii = _mapping(data.get("radii"), "radii", {"safety", "sensing"})
    rs_default = _finite(radii.get("safety", 0.0), "radii.safety", nonneg=True)
    rc_default = radii.get("sensing")
    q0, r_s, r_c = np.zeros((n, m)), np.zeros(n), np.zeros(n)
    for k, a in enumerate(agents):
        f = f"agents[{k}]"
        a = _mapping(a, f, AGENT_KEYS)
        if a.get("id") != k + 1 or isinstance(a.get("id"), bool):
            raise ScenarioError(f"{f}.id", f"agents must be listed with ids 1..{n} in order; expected {k + 1}, got {a.get('id')!r}")
        q0[k] = _vector(a.get("initial"), m, f"{f}.initial")
        r_s[k] = _finite(a.get("safety_radius", rs_default), f"{f}.safety_radius", nonneg=True)
        rc = a.get("sensing_radius", rc_default)
        if rc is None:
            raise ScenarioError(f"{f}.sensing_radius", "is required (or set radii.sensing)")
        r_c[k] = _finite(rc, f"{f}.sensing_radius", positive=True)
        if r_c[k] <= r_s[k]:
            raise ScenarioError(f"{f}.sensing_radius", f"must exceed the safety radius ({r_c[k]} <= {r_s[k]})")
    return q0, r_s, r_c


def _agent_extras(agents, robot: Robot) -> tuple[np.ndarray, tuple]:
    """The initial headings (n,) (zeros but for a unicycle) and the robot names of `agents:`."""
    given, names = [], []
    for k, a in enumerate(agents):
        h = a.get("initial_heading")
        if h is not None and not robot.unicycle:
            raise ScenarioError(f"agents[{k}].initial_heading", "only a unicycle has a heading (robot.model: unicycle)")
        given.append(None if h is None else _finite(h, f"agents[{k}].initial_heading"))
        name = a.get("name", f"robot_{k + 1}")
        if not isinstance(name, str) or not ROBOT_NAME.fullmatch(name):
            raise ScenarioError(f"agents[{k}].name", f"must be a ROS name (a letter, then letters, digits and single "
                                                     f"underscores), got {name!r}")
        if name in names:
            raise ScenarioError(f"agents[{k}].name", f"{name!r} is the name of agent {names.index(name) + 1} too")
        names.append(name)
    headings = initial_headings(len(agents), given, robot.heading_seed) if robot.unicycle else np.zeros(len(agents))
    return headings, tuple(names)


def _choice(v, allowed, field):
    if not isinstance(v, str) or v not in allowed:
        raise ScenarioError(field, f"must be one of {list(allowed)}, got {v!r}")
    return v


def _robot(data, m: int, formation: Formation) -> Robot:
    """The `robot:` section: the model, d (default 5 % of the mean edge length), a preset's
    geometry and limits, and the keys that override them."""
    r = _mapping(data, "robot", ROBOT_KEYS)
    model = _choice(r.get("model", "single_integrator"), MODELS, "robot.model")
    if model != "unicycle":
        extra = sorted(set(r) - {"model"})
        if extra:
            raise ScenarioError(f"robot.{extra[0]}", "only a unicycle has it (robot.model: unicycle)")
        return Robot()
    preset = r.get("preset")
    values = dict(PRESETS[_choice(preset, PRESETS, "robot.preset")]) if preset is not None else {}
    for key in LIMIT_FIELDS:
        if key in r:
            values[key] = _finite(r[key], f"robot.{key}", positive=True)
    d = r.get("projection_distance")
    d = PROJECTION_SHARE * float(np.mean(formation.d)) if d is None else _finite(d, "robot.projection_distance",
                                                                                positive=True)
    robot = Robot(model=model, projection_distance=d, preset=preset,
                  heading_seed=_seed(r.get("heading_seed"), "robot.heading_seed"), **values)
    _check_robot(robot, m)
    return robot


def _check_robot(robot: Robot, m: int) -> None:
    problem = robot.problem(m)
    if problem is not None:
        raise ScenarioError(f"robot.{problem[0]}", problem[1])


#: the `mujoco:` keys that may be 0
NONNEGATIVE = ("damping", "wheel_armature", "disturbance_gain")


def _mujoco(data) -> MujocoSpec:
    """The `mujoco:` section: the MuJoCo plant's parameters (each > 0; those in NONNEGATIVE >= 0)."""
    fields = {f.name: f.default for f in dataclasses.fields(MujocoSpec)}
    d = _mapping(data, "mujoco", set(fields))
    out = {}
    for key, value in d.items():
        if value is None and fields[key] is None:
            continue
        if key == "chassis_inertia":
            out[key] = tuple(_finite(x, f"mujoco.{key}[{k}]", positive=True) for k, x in enumerate(
                _list_of(value, 3, f"mujoco.{key}")))
        else:
            out[key] = _finite(value, f"mujoco.{key}", positive=key not in NONNEGATIVE, nonneg=True)
    return MujocoSpec(**out)


def _list_of(v, size, field) -> list:
    if not isinstance(v, (list, tuple)) or len(v) != size:
        raise ScenarioError(field, f"must be a list of {size} numbers or null, got {v!r}")
    return list(v)


def _check_plant(s: Scenario) -> None:
    """MuJoCo steps in discrete time, a whole number of physics steps per control period."""
    if s.plant != "mujoco":
        return
    if s.method != "sampled":
        raise ScenarioError("plant", "the MuJoCo plant steps in discrete time: it needs simulation.method sampled")
    per = s.dt / s.mujoco.timestep
    if per < 1.0 - 1e-9 or abs(per - round(per)) > 1e-9 * per:
        raise ScenarioError("mujoco.timestep", f"the control period {s.dt:g} s must be a whole number of physics "
                                               f"steps of {s.mujoco.timestep:g} s")


def _edges(edges_raw, n) -> tuple:
    """The `edges:` list as sorted pairs (i < j), each once."""
    if not isinstance(edges_raw, list) or not edges_raw:
        raise ScenarioError("edges", "must be a non-empty list of [i, j] pairs")
    edges, seen = [], set()
    for k, e in enumerate(edges_raw):
        f = f"edges[{k}]"
        if (not isinstance(e, (list, tuple)) or len(e) != 2
                or any(isinstance(x, bool) or not isinstance(x, int) for x in e)):
            raise ScenarioError(f, f"must be a pair of agent ids, got {e!r}")
        i, j = e
        if not (1 <= i <= n and 1 <= j <= n):
            raise ScenarioError(f, f"unknown agent id in {e} (agents are 1..{n})")
        if i == j:
            raise ScenarioError(f, f"self-loop {e}")
        key = (min(i, j), max(i, j))
        if key in seen:
            raise ScenarioError(f, f"duplicate edge {list(key)}")
        seen.add(key)
        edges.append(key)
    return tuple(edges)


def _formation(q_star, edges, q0, check_rigidity: bool) -> Formation:
    """The target framework, checked minimally and infinitesimally rigid at q* and at q(0)."""
    formation = Formation(q_star=q_star, edges=edges)
    n, m = formation.n, formation.m
    if np.any(formation.all_distances[~np.eye(n, dtype=bool)] <= 1e-12):
        raise ScenarioError("target", "two agents share a target position (some d_ij = 0)")
    if not check_rigidity:
        from .formation import expected_rank

        if formation.l != expected_rank(n, m):
            raise ScenarioError("edges", f"the graph is not minimally rigid: {formation.l} edges, "
                                         f"a minimally rigid graph in {m}D with {n} agents has {expected_rank(n, m)}")
        return formation
    rep = rigidity_report(q_star, formation.edges)
    if not rep.minimally_rigid:
        raise ScenarioError("edges", f"the graph is not minimally rigid: {formation.l} edges, "
                                     f"a minimally rigid graph in {m}D with {n} agents has {rep.expected_rank}")
    if not rep.infinitesimally_rigid:
        raise ScenarioError("edges", f"the target framework is not infinitesimally rigid: rank R(q*) = "
                                     f"{rep.rank} < {rep.expected_rank}")
    init_rep = rigidity_report(q0, formation.edges)
    if not init_rep.infinitesimally_rigid:
        raise ScenarioError("agents[*].initial", f"the initial framework is not infinitesimally rigid: rank R(q(0)) = "
                                                 f"{init_rep.rank} < {init_rep.expected_rank}")
    return formation


def _performance(data) -> tuple[fn.PerformanceSpec, float]:
    """The `performance:` section, and the aware law's declared delay bound in s."""
    perf_d = _mapping(data, "performance",
                      {"mu", "mu_upper", "mu_lower", "rho0", "rho_inf", "a", "rc_rule", "delay_bound_ms"})
    perf = fn.PerformanceSpec(
        mu=_finite(perf_d.get("mu"), "performance.mu", positive=True),
        mu_upper=_finite(perf_d.get("mu_upper"), "performance.mu_upper", positive=True),
        mu_lower=_finite(perf_d.get("mu_lower"), "performance.mu_lower", positive=True),
        rho0=_finite(perf_d.get("rho0", 1.0), "performance.rho0", positive=True),
        rho_inf=_finite(perf_d.get("rho_inf"), "performance.rho_inf", positive=True),
        a=_finite(perf_d.get("a"), "performance.a", positive=True),
        rc_rule=perf_d.get("rc_rule", "algorithm"))
    if perf.rc_rule not in fn.RC_RULES:
        raise ScenarioError("performance.rc_rule", f"must be one of {list(fn.RC_RULES)}, got {perf.rc_rule!r}")
    if perf.rho_inf >= perf.rho0:
        raise ScenarioError("performance.rho_inf", f"must be < rho0 ({perf.rho_inf} >= {perf.rho0})")
    delay_bound_s = _finite(perf_d.get("delay_bound_ms", 0.0), "performance.delay_bound_ms", nonneg=True) / 1e3
    return perf, delay_bound_s


def _controller(data) -> tuple[str, float, float, RobustParams]:
    """The `controller:` section: the law, PPC's and the conventional law's k, the robust law."""
    ctrl = _mapping(data, "controller", {"law", "k", "conventional", "robust_conventional"})
    law = ctrl.get("law", "ppc")
    if law not in LAWS:
        raise ScenarioError("controller.law", f"must be one of {list(LAWS)}, got {law!r}")
    conv = _mapping(ctrl.get("conventional"), "controller.conventional", {"k"})
    rob = _mapping(ctrl.get("robust_conventional"), "controller.robust_conventional", {"k", "epsilon", "theta", "w"})
    robust = RobustParams(
        k=_finite(rob.get("k", 0.3), "controller.robust_conventional.k", positive=True),
        epsilon=_finite(rob.get("epsilon", 0.01), "controller.robust_conventional.epsilon", positive=True),
        theta=_finite(rob.get("theta", 0.01), "controller.robust_conventional.theta", positive=True),
        w=_finite(rob.get("w", 1.5), "controller.robust_conventional.w", positive=True))
    k_ppc = _finite(ctrl.get("k"), "controller.k", positive=True)
    k_conventional = _finite(conv.get("k", 0.3), "controller.conventional.k", positive=True)
    return law, k_ppc, k_conventional, robust


def _leader(data, n, m) -> tuple[int | None, Profile | None]:
    """The `leader:` section: the leader's id and the desired centroid velocity v_d(t)."""
    if data is None:
        return None, None
    ld = _mapping(data, "leader", {"agent", "velocity"})
    leader = ld.get("agent")
    if isinstance(leader, bool) or not isinstance(leader, int) or not 1 <= leader <= n:
        raise ScenarioError("leader.agent", f"must be an agent id in 1..{n}, got {leader!r}")
    return leader, parse_profile(ld.get("velocity"), n=None, m=m, path="leader.velocity")


def _simulation(data) -> tuple[float, float, str]:
    """The `simulation:` section: duration (s), rate (Hz) and method."""
    sim = _mapping(data, "simulation", {"duration", "rate_hz", "method"})
    method = sim.get("method", "continuous")
    if method not in METHODS:
        raise ScenarioError("simulation.method", f"must be one of {list(METHODS)}, got {method!r}")
    return (_finite(sim.get("duration"), "simulation.duration", positive=True),
            _finite(sim.get("rate_hz", 1000.0), "simulation.rate_hz", positive=True), method)


def _check_edges(s: Scenario) -> None:
    """Radius feasibility, the robustness constants, and Algorithm 1 at t = 0."""
    d = s.formation.d
    r_sij, r_cij = s.edge_radii()
    p = s.performance
    for k, (i, j) in enumerate(s.formation.edges):
        f = f"edges[{k}] ({i},{j})"
        if d[k] <= r_sij[k]:
            raise ScenarioError(f, f"d_ij = {d[k]:.6g} <= r_si + r_sj = {r_sij[k]:.6g}: the agents would collide")
        if d[k] >= r_cij[k]:
            raise ScenarioError(f, f"d_ij = {d[k]:.6g} >= r_cij = {r_cij[k]:.6g}: the agents cannot sense each other")
        if p.mu_upper > r_cij[k] - d[k]:
            raise ScenarioError("performance.mu_upper", f"must be <= r_cij - d_ij = {r_cij[k] - d[k]:.6g} on {f}")
        if p.mu_lower > d[k] - r_sij[k]:
            raise ScenarioError("performance.mu_lower", f"must be <= d_ij - r_sij = {d[k] - r_sij[k]:.6g} on {f}")
    try:
        s.initial_funnel()
    except fn.InadmissibleInitialState as exc:
        i, j = s.formation.edges[exc.edge]
        raise ScenarioError(f"edges[{exc.edge}] ({i},{j})", str(exc).split(": ", 1)[1]) from None


def random_formation_scenario(n: int, m: int, seed: int, law: str = "ppc", noise: float = 0.05,
                              rate_hz: float = 1000.0, duration: float = 1.0, check_rigidity: bool = True) -> Scenario:
    """A synthetic scenario: a random minimally rigid (Henneberg) formation of n agents in mD,
    started off its target by Gaussian noise; no disturbance. For benchmarks and property tests
    (check_rigidity=False: see scenario_from_dict)."""
    from .formation import henneberg_formation

    f = henneberg_formation(n, m, seed, spread=1.5 * n ** (1 / m))
    rng = np.random.default_rng(seed + 1)
    r_s = min(0.01, 0.25 * float(f.d.min()))  # a few random targets have an edge under 2 cm
    tail, head = f.edge_index
    for _ in range(1000):  # a short edge can take noise that leaves Algorithm 1 no room: redraw
        q0 = f.q_star + rng.normal(scale=noise, size=f.q_star.shape)
        if np.all(np.linalg.norm(q0[tail] - q0[head], axis=1) - f.d > -0.5 * (f.d - 2 * r_s)):
            break
    mu_lo = min(0.3, 0.5 * (float(f.d.min()) - 2 * r_s))
    return scenario_from_dict(dict(
        name=f"random_{m}d_{n}", dimension=m,
        agents=[dict(id=i + 1, initial=q0[i].tolist()) for i in range(n)],
        radii=dict(safety=r_s, sensing=100.0), target=dict(positions=f.q_star.tolist()),
        edges=[list(e) for e in f.edges],
        performance=dict(mu=0.12, mu_upper=0.3, mu_lower=mu_lo, rho0=1.0, rho_inf=0.03, a=1.0),
        controller=dict(law=law, k=0.3),
        simulation=dict(duration=duration, rate_hz=rate_hz, method="sampled")), check_rigidity=check_rigidity)
